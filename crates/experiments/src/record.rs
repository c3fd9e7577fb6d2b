//! The stored form of a finished episode, one JSON line each.

use std::collections::BTreeMap;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::episode::{Diagnostics, EpisodeObserver, Outcome, Replay, StepReport};

/// Summary of per-step wall times; excluded from determinism comparisons.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TimingSummary {
    /// Wall time of the whole episode, seconds.
    pub episode_s: f64,
    /// Mean seconds per step.
    pub step_mean_s: f64,
    /// Median seconds per step.
    pub step_p50_s: f64,
    /// 95th percentile seconds per step.
    pub step_p95_s: f64,
    /// Slowest step, seconds.
    pub step_max_s: f64,
    /// Mean seconds per step by component (`model`, `solver`, `env`, ...).
    pub components_mean_s: BTreeMap<String, f64>,
    /// When the record was written, seconds since the Unix epoch.
    pub finished_unix_s: f64,
}

/// Where a record came from, so results can be traced to code and config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The config checkout's commit at run time: `<sha>`, `<sha>-dirty-<hash of the changes>`
    /// or `unknown` ([`crate::provenance::git_commit`]).
    pub commit: String,
    /// Crate and component versions; always has `pbs_build` ([`crate::provenance::versions`]).
    pub versions: BTreeMap<String, String>,
    /// Hash of the experiment's set of runs.
    pub config_hash: String,
    /// Model content hash.
    pub model_hash: String,
}

/// One finished episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Stable run id.
    pub run_id: String,
    /// Experiment name.
    pub experiment: String,
    /// Environment id.
    pub env: String,
    /// Dataset label.
    pub dataset: String,
    /// Decoder entry name.
    pub decoder: String,
    /// Decoder kind.
    pub decoder_kind: String,
    /// Variant label.
    pub variant: String,
    /// Resolved decoder params.
    pub params: toml::Table,
    /// Swept keys and values.
    pub swept: BTreeMap<String, toml::Value>,
    /// Episode seed.
    pub seed: u64,
    /// Configured maximum length.
    pub episode_length: u64,
    /// The model runtime it played on (ONNX Runtime in records that predate the choice).
    #[serde(default)]
    pub runtime: crate::ModelRuntime,
    /// Undiscounted return.
    pub raw_return: f64,
    /// D4RL-normalised return.
    pub normalized_return: f64,
    /// Steps taken.
    pub length: u64,
    /// How it ended.
    pub outcome: Outcome,
    /// Decoder diagnostics summary.
    pub diagnostics: Diagnostics,
    /// Per-step series (e.g. `effective_beam_width`).
    pub series: BTreeMap<String, Vec<f64>>,
    /// Start state and executed actions, for `pbs verify` (absent in records made before they
    /// were kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay: Option<Replay>,
    /// Timings (the only part allowed to differ between identical runs).
    pub timing: TimingSummary,
    /// Provenance.
    pub provenance: Provenance,
}

impl EpisodeRecord {
    /// The record with timings cleared: what must be identical across reruns of one spec.
    pub fn without_timing(&self) -> EpisodeRecord {
        EpisodeRecord {
            timing: TimingSummary::default(),
            ..self.clone()
        }
    }
}

impl EpisodeRecord {
    /// The outcome of the episode without timings, code provenance or the file it was played
    /// from: two records of one run that differ here come from nondeterministic code. The run
    /// id already fixes everything that decides the episode (env, dataset, model hash, decoder,
    /// params, seed, length), so the experiment's name and `config_hash` (the set of runs in
    /// the file) are cleared: a run played from a subset config is the same run.
    pub fn result_part(&self) -> EpisodeRecord {
        let mut r = self.without_timing();
        r.experiment.clear();
        r.provenance.commit.clear();
        r.provenance.versions.clear();
        r.provenance.config_hash.clear();
        r
    }
}

/// Collects per-step timings and forwards step counts to a progress callback.
pub(crate) struct TimingObserver<'a> {
    steps: Vec<f64>,
    components: BTreeMap<String, f64>,
    on_step: &'a mut dyn FnMut(),
}

impl<'a> TimingObserver<'a> {
    pub fn new(on_step: &'a mut dyn FnMut()) -> Self {
        TimingObserver {
            steps: Vec::new(),
            components: BTreeMap::new(),
            on_step,
        }
    }

    /// The summary over all steps seen; `episode` is the measured wall time.
    pub fn summary(mut self, episode: Duration, finished_unix_s: f64) -> TimingSummary {
        let n = self.steps.len();
        let mean = if n == 0 {
            0.0
        } else {
            self.steps.iter().sum::<f64>() / n as f64
        };
        self.steps.sort_by(f64::total_cmp);
        let pct = |q: f64| {
            if n == 0 {
                0.0
            } else {
                self.steps[((q * (n - 1) as f64).round() as usize).min(n - 1)]
            }
        };
        TimingSummary {
            episode_s: episode.as_secs_f64(),
            step_mean_s: mean,
            step_p50_s: pct(0.5),
            step_p95_s: pct(0.95),
            step_max_s: self.steps.last().copied().unwrap_or(0.0),
            components_mean_s: self
                .components
                .into_iter()
                .map(|(k, total)| (k, if n == 0 { 0.0 } else { total / n as f64 }))
                .collect(),
            finished_unix_s,
        }
    }
}

impl EpisodeObserver for TimingObserver<'_> {
    fn on_step(&mut self, step: &StepReport<'_>) {
        let mut total = 0.0;
        for (name, d) in step.components {
            let s = d.as_secs_f64();
            total += s;
            *self.components.entry((*name).to_string()).or_insert(0.0) += s;
        }
        self.steps.push(total);
        (self.on_step)();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_summary_matches_hand_computation() {
        let mut ticks = 0;
        let mut tick = || ticks += 1;
        let mut obs = TimingObserver::new(&mut tick);
        for ms in [1u64, 2, 3, 4] {
            let c = [
                ("model", Duration::from_millis(ms)),
                ("env", Duration::from_millis(1)),
            ];
            obs.on_step(&StepReport {
                reward: 0.0,
                components: &c,
            });
        }
        let s = obs.summary(Duration::from_secs(1), 0.0);
        assert_eq!(ticks, 4);
        // Steps are 2, 3, 4, 5 ms: mean 3.5, median index round(1.5)=2 -> 4 ms, max 5 ms.
        assert!((s.step_mean_s - 0.0035).abs() < 1e-12);
        assert!((s.step_p50_s - 0.004).abs() < 1e-12);
        assert!((s.step_max_s - 0.005).abs() < 1e-12);
        assert!((s.components_mean_s["model"] - 0.0025).abs() < 1e-12);
        assert!((s.components_mean_s["env"] - 0.001).abs() < 1e-12);
    }
}
