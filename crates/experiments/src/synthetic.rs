//! A synthetic workload for exercising the experiment machinery (configs, parallel runs,
//! resume after SIGKILL, sharding, Slurm, reports) without a model or simulator. Returns are a
//! deterministic function of the spec: a seeded random walk whose mean depends on the decoder
//! params, so ablation curves and significance tests have something to find.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

use crate::episode::{
    Diagnostics, EpisodeObserver, EpisodeResult, EpisodeRunner, Outcome, StepReport,
};
use crate::error::RunError;
use crate::model_runtime::ModelRuntime;
use crate::plan::RunSpec;
use crate::validate::{DecoderValidator, EnvModelChecker, ModelInfo, ParamError};

/// Synthetic episodes: `params.delay_ms` (default 0) sleeps per step, so tests can kill a run
/// mid-way; `params.fail = true` makes every episode fail.
#[derive(Debug, Default, Clone, Copy)]
pub struct SyntheticRunner;

fn num(params: &toml::Table, key: &str, default: f64) -> f64 {
    match params.get(key) {
        Some(toml::Value::Float(f)) => *f,
        Some(toml::Value::Integer(i)) => *i as f64,
        _ => default,
    }
}

/// Mean normalised score of a variant: PBS peaks at delta = 1, alpha = 0.5; beam at 75.
fn quality(spec: &RunSpec) -> (f64, f64) {
    let p = &spec.params;
    match spec.decoder_kind.as_str() {
        "pbs" => {
            let d = num(p, "delta", 1.0).max(1e-9).log10();
            let a = num(p, "alpha", 0.5) - 0.5;
            (82.0 - 3.0 * d * d - 20.0 * a * a, 4.0)
        }
        "beam" => (78.0 + num(p, "bonus", 0.0), 12.0),
        _ => (70.0, 8.0),
    }
}

fn seed_of(spec: &RunSpec) -> u64 {
    let h = Sha256::digest(format!("{}|{}|{}", spec.dataset, spec.variant, spec.seed).as_bytes());
    u64::from_le_bytes(h[..8].try_into().expect("8 bytes"))
}

impl EpisodeRunner for SyntheticRunner {
    fn run_episode(
        &self,
        spec: &RunSpec,
        observer: &mut dyn EpisodeObserver,
    ) -> Result<EpisodeResult, RunError> {
        if spec.params.get("fail") == Some(&toml::Value::Boolean(true)) {
            return Err(RunError::new("synthetic failure requested by params.fail"));
        }
        let delay = Duration::from_micros((num(&spec.params, "delay_ms", 0.0) * 1000.0) as u64);
        let (mean, std) = quality(spec);
        let mut rng = ChaCha8Rng::seed_from_u64(seed_of(spec));
        // Per-episode level, then per-step rewards around it.
        let level = mean + std * gaussian(&mut rng);
        let n = spec.episode_length;
        let mut raw = 0.0;
        let mut widths = Vec::with_capacity(n as usize);
        for t in 0..n {
            let t0 = Instant::now();
            let r = level / 100.0 + 0.01 * gaussian(&mut rng);
            raw += r;
            let width = match spec.decoder_kind.as_str() {
                "pbs" => 4.0 + 2.0 * (t as f64 / n as f64) + rng.random_range(0.0..1.0),
                _ => num(&spec.params, "beam_width", 8.0),
            };
            widths.push(width);
            std::thread::sleep(delay);
            let total = t0.elapsed();
            let c = [
                ("model", total.mul_f64(0.7)),
                ("solver", total.mul_f64(0.2)),
                ("env", total.mul_f64(0.1)),
            ];
            observer.on_step(&StepReport {
                reward: r,
                components: &c,
            });
        }
        let mean_width = widths.iter().sum::<f64>() / widths.len().max(1) as f64;
        Ok(EpisodeResult {
            raw_return: raw,
            normalized_return: 100.0 * raw / n as f64,
            length: n,
            outcome: Outcome::TimeLimit,
            diagnostics: Diagnostics {
                mean_effective_beam_width: Some(mean_width),
                ..Diagnostics::default()
            },
            series: BTreeMap::from([("effective_beam_width".to_string(), widths)]),
            replay: None,
        })
    }

    fn versions(&self) -> BTreeMap<String, String> {
        BTreeMap::from([("synthetic-runner".to_string(), "1".to_string())])
    }
}

fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    // Box-Muller; u1 in (0, 1] keeps the log finite.
    let u1: f64 = 1.0 - rng.random_range(0.0..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Parameter rules of the synthetic decoder kinds. The keys they share with the real decoders
/// (`beam_width`, `delta`, `alpha`, `backend`) follow the decoders registry's rules,
/// so a table is accepted here exactly when the registry accepts it (the root package's
/// `tests/synthetic_validator.rs` compares the two); [`SYNTHETIC_ONLY_KEYS`] are the
/// workload's own knobs, which no real decoder has.
#[derive(Debug, Default, Clone, Copy)]
pub struct SyntheticDecoders;

/// The built-in backend names of the decoders' `Registry`.
const BACKENDS: &[&str] = &["clarabel", "osqp", "native"];

/// Keys of the synthetic workload only: `bonus` (shifts beam's mean return), `delay_ms`
/// (sleep per step), `fail` (every episode fails).
pub const SYNTHETIC_ONLY_KEYS: &[&str] = &["bonus", "delay_ms", "fail"];

impl SyntheticDecoders {
    /// The keys `kind` accepts: real keys of that decoder, then synthetic-only ones.
    pub fn keys(kind: &str) -> &'static [&'static str] {
        match kind {
            "beam" => &["beam_width", "bonus", "delay_ms", "fail"],
            "pbs" => &[
                "beam_width",
                "delta",
                "alpha",
                "backend",
                "delay_ms",
                "fail",
            ],
            _ => &["beam_width", "delay_ms", "fail"],
        }
    }
}

/// `None` when `v` is a valid value of `key`, else the rule it breaks. The real rules:
/// `beam_width` is an integer >= 1 (`usize`, `positive` in the decoders'
/// config), `delta` and `alpha` finite numbers >= 0 (`non_negative` in the decoders' config;
/// TOML integers are numbers too), `backend` a built-in backend of the decoders' `Registry`.
fn broken_rule(key: &str, v: &toml::Value) -> Option<String> {
    let number = match v {
        toml::Value::Float(f) => Some(*f),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    };
    let (ok, rule) = match key {
        "beam_width" => (
            matches!(v.as_integer(), Some(w) if w >= 1),
            "an integer >= 1".to_string(),
        ),
        "delta" | "alpha" => (
            number.is_some_and(|x| x.is_finite() && x >= 0.0),
            "a finite number >= 0".to_string(),
        ),
        "backend" => (
            matches!(v.as_str(), Some(b) if BACKENDS.contains(&b)),
            format!("one of {}", BACKENDS.join(", ")),
        ),
        "fail" => (v.is_bool(), "a boolean".to_string()),
        _ => (number.is_some(), "a number".to_string()),
    };
    (!ok).then_some(rule)
}

impl DecoderValidator for SyntheticDecoders {
    fn kinds(&self) -> Vec<String> {
        ["beam", "pbs", "sampling"].map(String::from).to_vec()
    }

    /// Checks the table and resolves it as the registry resolves these keys: `delta` and
    /// `alpha` are float fields, so an integer reads as the same float; nothing else changes
    /// (the synthetic kinds fill in no defaults).
    fn resolve(&self, kind: &str, params: &toml::Table) -> Result<toml::Table, ParamError> {
        let allowed = Self::keys(kind);
        let mut resolved = params.clone();
        for (k, v) in params {
            if !allowed.contains(&k.as_str()) {
                return Err(ParamError::field(
                    k,
                    format!("unknown parameter; allowed: {}", allowed.join(", ")),
                ));
            }
            if let Some(rule) = broken_rule(k, v) {
                return Err(ParamError::field(k, format!("got {v}, expected {rule}")));
            }
            if let ("delta" | "alpha", toml::Value::Integer(i)) = (k.as_str(), v) {
                resolved.insert(k.clone(), toml::Value::Float(*i as f64));
            }
        }
        Ok(resolved)
    }
}

/// Environment ids of the locomotion suite; a model directory must hold a `model.json` whose
/// `env` field names the same environment (the check the real model crate makes in full).
#[derive(Debug, Default, Clone, Copy)]
pub struct SyntheticModels;

impl EnvModelChecker for SyntheticModels {
    fn env_ids(&self) -> Vec<String> {
        ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"]
            .map(String::from)
            .to_vec()
    }

    fn check(&self, env: &str, model: &Path, _: ModelRuntime) -> Result<ModelInfo, String> {
        let meta = model.join("model.json");
        let text = std::fs::read_to_string(&meta)
            .map_err(|e| format!("cannot read {}: {e}", meta.display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| format!("{}: {e}", meta.display()))?;
        let exported_for = v.get("env").and_then(|e| e.as_str()).unwrap_or("");
        if exported_for != env {
            return Err(format!("it was exported for {exported_for:?}, not {env:?}"));
        }
        let h = Sha256::digest(text.as_bytes());
        Ok(ModelInfo {
            hash: h[..8].iter().map(|b| format!("{b:02x}")).collect(),
        })
    }
}

/// The synthetic validators together.
pub fn validators() -> crate::validate::Validators<'static> {
    crate::validate::Validators {
        decoders: &SyntheticDecoders,
        models: &SyntheticModels,
    }
}
