//! Expansion of an experiment into runs, with stable run ids.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::Experiment;
use crate::model_runtime::ModelRuntime;

/// Everything an [`crate::EpisodeRunner`] needs to run one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    /// Stable id: a hash of what determines the episode (see [`run_id`]).
    pub run_id: String,
    /// The id this run had before ids hashed the resolved params ([`legacy_run_id`]): records
    /// stored under it count as this run's.
    pub legacy_run_id: String,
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
    /// Decoder params as resolved by the registry: what the record holds, the run id hashes
    /// and the decoder is built from.
    pub params: toml::Table,
    /// Swept keys and their values in this variant.
    pub swept: BTreeMap<String, toml::Value>,
    /// Episode seed: env reset and decoder RNG derive from it.
    pub seed: u64,
    /// Maximum steps.
    pub episode_length: u64,
    /// The model runtime the episode plays on (ONNX Runtime where a stored spec predates it).
    #[serde(default)]
    pub runtime: ModelRuntime,
}

/// All runs of `exp`, ordered env, decoder variant, seed.
pub fn expand(exp: &Experiment) -> Vec<RunSpec> {
    let mut runs = Vec::new();
    for (env_index, env) in exp.envs.iter().enumerate() {
        for (entry, variants) in exp.decoders.iter().zip(&exp.variants) {
            for variant in variants {
                let written = env.resolve(&entry.name, &variant.params);
                for &seed in entry.seeds.as_ref().unwrap_or(&exp.seeds) {
                    let mut spec = RunSpec {
                        run_id: String::new(),
                        legacy_run_id: String::new(),
                        env: env.id.clone(),
                        dataset: env.dataset.clone(),
                        model: env.model.clone(),
                        model_hash: env.model_hash.clone(),
                        decoder: entry.name.clone(),
                        decoder_kind: entry.kind.clone(),
                        variant: variant.label.clone(),
                        params: variant.resolved[env_index].clone(),
                        swept: variant.swept.clone(),
                        seed,
                        episode_length: exp.episode_length,
                        runtime: exp.runtime,
                    };
                    spec.run_id = run_id(&spec);
                    spec.legacy_run_id = legacy_run_id(&spec, &written);
                    runs.push(spec);
                }
            }
        }
    }
    runs
}

/// A hex id from env, dataset, model hash, decoder name, kind and resolved params, seed and
/// episode length, through a canonical text form (sorted keys, exact float digits). The params
/// are the registry's resolved table, so spellings of one configuration (`delta = 1`,
/// `delta = 1.0`, or the default left out) share an id, and key order, formatting, comments or
/// the model's location on disk do not change it. Renaming a decoder entry gives new ids
/// (entries with equal params stay distinct).
pub fn run_id(spec: &RunSpec) -> String {
    hash_run("v2", spec, &spec.params)
}

/// The id of `spec` as runs had it before ids hashed resolved params: the same hash over the
/// params `written` in the config (sweep values and `[env.params]` applied, nothing resolved).
/// Records made then carry it.
pub fn legacy_run_id(spec: &RunSpec, written: &toml::Table) -> String {
    hash_run("v1", spec, written)
}

fn hash_run(version: &str, spec: &RunSpec, params: &toml::Table) -> String {
    let mut text = String::new();
    text.push_str(version);
    text.push('\n');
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
    canonical(&toml::Value::Table(params.clone()), &mut text);
    text.push_str(&format!(
        "\nseed={}\nepisode_length={}\n",
        spec.seed, spec.episode_length
    ));
    // Only a runtime other than ONNX Runtime joins the text, so ids made before the runtime
    // was configurable stay valid for the runs they name.
    if spec.runtime != ModelRuntime::Onnx {
        text.push_str(&format!("runtime={}\n", spec.runtime));
    }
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
