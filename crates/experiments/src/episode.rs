//! The seam between this crate and the code that actually plays an episode (env + model +
//! decoder): the runner trait, what it reports per step and what it returns.

use std::collections::BTreeMap;
use std::time::Duration;

use portfolio::{SolveStatus, SolverEvent};
use serde::{Deserialize, Serialize};

use crate::error::RunError;
use crate::plan::RunSpec;

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Ran for the full episode length (time limit).
    TimeLimit,
    /// The environment terminated it early (e.g. the hopper fell).
    Terminated,
    /// The simulation became unstable (non-finite state); the return counts the steps before.
    Diverged,
}

/// Decoder diagnostics summarised over the episode.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Diagnostics {
    /// Mean effective beam width over planning steps (PBS: 1 / sum of squared weights).
    pub mean_effective_beam_width: Option<f64>,
    /// Portfolio QP solves that failed (the decoder then used its documented recovery).
    pub solver_failures: u64,
    /// Any further decoder-specific scalars (kept open so decoders can add their own).
    pub extra: BTreeMap<String, f64>,
    /// How many accepted QP solves ended with each status (absent from records made before it
    /// was kept, and for decoders that solve none).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub solver_statuses: BTreeMap<SolveStatus, u64>,
    /// Every failed QP solve: where, which backend, why, and what the decoder did next.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub solver_events: Vec<RecordedSolverEvent>,
}

/// A failed QP solve as a record keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedSolverEvent {
    /// Episode step (0-based) whose plan it belongs to.
    pub step: u64,
    /// Planning step within that plan's horizon.
    pub planning_step: usize,
    /// The backend, the failure and the recovery.
    #[serde(flatten)]
    pub event: SolverEvent,
}

/// What a runner returns for one finished episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeResult {
    /// Undiscounted sum of rewards.
    pub raw_return: f64,
    /// D4RL-normalised return (0 = random, 100 = expert).
    pub normalized_return: f64,
    /// Steps taken.
    pub length: u64,
    /// How it ended.
    pub outcome: Outcome,
    /// Diagnostics summary.
    pub diagnostics: Diagnostics,
    /// Per-step series kept for plots, e.g. `effective_beam_width`.
    pub series: BTreeMap<String, Vec<f64>>,
    /// What replays the episode in another simulator (absent where a runner has no simulator).
    pub replay: Option<Replay>,
}

/// The episode as an independent simulator replays it: the state after the seeded reset and
/// every executed action, as exact `f64` (JSON's shortest round-trip form).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Replay {
    /// Generalised positions after the reset.
    pub qpos: Vec<f64>,
    /// Generalised velocities after the reset.
    pub qvel: Vec<f64>,
    /// The action executed at each step, in order.
    pub actions: Vec<Vec<f64>>,
}

/// One environment step as reported to the observer: its reward and where the time went.
#[derive(Debug, Clone, Copy)]
pub struct StepReport<'a> {
    /// The reward of this step.
    pub reward: f64,
    /// Time per component (e.g. `model`, `solver`, `env`), summing to the step's time.
    pub components: &'a [(&'a str, Duration)],
}

/// Receives every step of a running episode: drives the progress bars and the per-step
/// timing summary, so runners never print or time things themselves.
pub trait EpisodeObserver {
    /// Called once after each environment step.
    fn on_step(&mut self, step: &StepReport<'_>);
}

/// Plays one episode. The binary implements it over env + model + decoder; tests use
/// [`crate::synthetic::SyntheticRunner`]. Must be deterministic given the spec (the seed).
pub trait EpisodeRunner: Sync {
    /// Runs `spec`, reporting each step to `observer`.
    fn run_episode(
        &self,
        spec: &RunSpec,
        observer: &mut dyn EpisodeObserver,
    ) -> Result<EpisodeResult, RunError>;

    /// Versions of the components it runs (e.g. `onnxruntime`, `mujoco`), for provenance.
    fn versions(&self) -> BTreeMap<String, String> {
        BTreeMap::new()
    }
}
