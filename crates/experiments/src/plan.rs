//! Expansion of an experiment into runs, with stable run ids.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::Experiment;

/// Everything an [`crate::EpisodeRunner`] needs to run one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    /// Stable id: a hash of what determines the episode (see [`run_id`]).
    pub run_id: String,
    /// Environment id.
    pub env: String,
    /// Dataset label (table row).
    pub dataset: String,
    /// Model directory.
    pub model: PathBuf,
    /// Model content hash.
    pub model_hash: String,
    /// Decoder entry name.
    pub decoder: String,
    /// Decoder kind.
    pub decoder_kind: String,
    /// Variant label (entry name plus swept values).
    pub variant: String,
    /// Resolved decoder params.
    pub params: toml::Table,
    /// Swept keys and their values in this variant.
    pub swept: BTreeMap<String, toml::Value>,
    /// Episode seed: env reset and decoder RNG derive from it.
    pub seed: u64,
    /// Maximum steps.
    pub episode_length: u64,
}

/// All runs of `exp`, ordered env, decoder variant, seed.
pub fn expand(exp: &Experiment) -> Vec<RunSpec> {
    let mut runs = Vec::new();
    for env in &exp.envs {
        for (entry, variants) in exp.decoders.iter().zip(&exp.variants) {
            for variant in variants {
                for &seed in &exp.seeds {
                    let mut spec = RunSpec {
                        run_id: String::new(),
                        env: env.id.clone(),
                        dataset: env.dataset.clone(),
                        model: env.model.clone(),
                        model_hash: env.model_hash.clone(),
                        decoder: entry.name.clone(),
                        decoder_kind: entry.kind.clone(),
                        variant: variant.label.clone(),
                        params: env.resolve(&entry.name, &variant.params),
                        swept: variant.swept.clone(),
                        seed,
                        episode_length: exp.episode_length,
                    };
                    spec.run_id = run_id(&spec);
                    runs.push(spec);
                }
            }
        }
    }
    runs
}

/// A hex id from env, dataset, model hash, decoder name, kind and resolved params, seed and
/// episode length, through a canonical text form (sorted keys, exact float digits), so it does
/// not change with key order, formatting, comments or the model's location on disk. Renaming
/// a decoder entry gives new ids (entries with equal params stay distinct).
pub fn run_id(spec: &RunSpec) -> String {
    let mut text = String::new();
    text.push_str("v1\n");
    for (k, v) in [
        ("env", &spec.env),
        ("dataset", &spec.dataset),
        ("model_hash", &spec.model_hash),
        ("decoder", &spec.decoder),
        ("kind", &spec.decoder_kind),
    ] {
        text.push_str(&format!("{k}={v:?}\n"));
    }
    text.push_str("params=");
    canonical(&toml::Value::Table(spec.params.clone()), &mut text);
    text.push_str(&format!(
        "\nseed={}\nepisode_length={}\n",
        spec.seed, spec.episode_length
    ));
    let digest = Sha256::digest(text.as_bytes());
    digest[..12].iter().map(|b| format!("{b:02x}")).collect()
}

/// A hash of the experiment's set of runs; records carry it so results of different
/// configs are told apart.
pub fn config_hash(name: &str, runs: &[RunSpec]) -> String {
    let mut ids: Vec<&str> = runs.iter().map(|r| r.run_id.as_str()).collect();
    ids.sort_unstable();
    let mut h = Sha256::new();
    h.update(name.as_bytes());
    for id in ids {
        h.update(b"\n");
        h.update(id.as_bytes());
    }
    h.finalize()[..12]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn canonical(v: &toml::Value, out: &mut String) {
    match v {
        toml::Value::String(s) => out.push_str(&format!("{s:?}")),
        toml::Value::Integer(i) => out.push_str(&format!("i{i}")),
        toml::Value::Float(f) => out.push_str(&format!("f{f:?}")),
        toml::Value::Boolean(b) => out.push_str(&format!("{b}")),
        toml::Value::Datetime(d) => out.push_str(&format!("d{d}")),
        toml::Value::Array(a) => {
            out.push('[');
            for (i, x) in a.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                canonical(x, out);
            }
            out.push(']');
        }
        toml::Value::Table(t) => {
            let sorted: BTreeMap<&String, &toml::Value> = t.iter().collect();
            out.push('{');
            for (i, (k, x)) in sorted.into_iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                out.push_str(&format!("{k:?}:"));
                canonical(x, out);
            }
            out.push('}');
        }
    }
}
