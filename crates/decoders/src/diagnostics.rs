//! What every decoder reports about a plan: per-step candidate scores, the decoder's own named
//! metrics, QP solves and their failures, and where the time went.

use std::collections::BTreeMap;

use serde::Serialize;

pub use portfolio::{Recovery, SolveFailure, SolveReport, SolverEvent};

/// Wall-clock time of one plan, split by component (seconds).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Timings {
    /// Inside the model (`begin`, `step`, `reorder`).
    pub model: f64,
    /// Scoring and pruning, solver excluded.
    pub scoring: f64,
    /// Inside QP backends.
    pub solver: f64,
    /// Everything else: sampling tokens, moments, bookkeeping.
    pub other: f64,
    /// The whole plan.
    pub total: f64,
}

impl Timings {
    /// Adds `other`'s components to `self` (to aggregate many plans).
    pub fn accumulate(&mut self, other: &Timings) {
        self.model += other.model;
        self.scoring += other.scoring;
        self.solver += other.solver;
        self.other += other.other;
        self.total += other.total;
    }
}

/// What happened at one planning step (one expand / score / prune round).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StepDiagnostics {
    /// Planning step `t` within the horizon.
    pub step: usize,
    /// Score of every candidate, as used to prune (the decoder's own score).
    pub scores: Vec<f64>,
    /// Discounted return estimate of every candidate (TT's value; calibrated for PBS).
    pub returns: Vec<f64>,
    /// Candidates kept, in beam order (duplicates allowed).
    pub kept: Vec<usize>,
    /// Number of distinct candidates among `kept`.
    pub distinct_candidates: usize,
    /// Number of distinct token sequences among the kept beams: the effective beam width.
    pub effective_beam_width: usize,
    /// The decoder's own metrics of this step, by name (PBS: its portfolio's effective size,
    /// spreads, ...), reported with [`StepDiagnostics::metric`]. By default
    /// ([`crate::Decoder::plan_metrics`]) each becomes one value per plan, its mean over the
    /// plan's steps.
    pub metrics: BTreeMap<String, f64>,
    /// The QP solve whose result the decoder used at this step, if it solved one.
    pub solve: Option<SolveReport>,
    /// Failed QP solves at this step, each with what the decoder did next.
    pub solver_events: Vec<SolverEvent>,
    /// Seconds spent in QP backends at this step (counted into [`Timings::solver`]).
    pub solver_time: f64,
}

/// Everything reported about one plan.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PlanDiagnostics {
    /// Decoder name.
    pub decoder: String,
    /// One entry per planning step.
    pub steps: Vec<StepDiagnostics>,
    /// Final beam (index into the last step's `kept`) whose plan was returned.
    pub chosen_beam: usize,
    /// Time split.
    pub timings: Timings,
}

impl StepDiagnostics {
    /// Reports the decoder's metric `name` at this step (a non-finite value is skipped when
    /// the runner averages).
    pub fn metric(&mut self, name: &str, value: f64) {
        self.metrics.insert(name.to_string(), value);
    }
}

impl PlanDiagnostics {
    /// All solver failures of the plan.
    pub fn solver_events(&self) -> impl Iterator<Item = &SolverEvent> {
        self.steps.iter().flat_map(|s| s.solver_events.iter())
    }
}
