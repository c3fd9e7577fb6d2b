//! What every decoder reports about a plan: per-step candidate scores (and, for PBS, the
//! portfolio), solver incidents, and where the time went.

use serde::Serialize;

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

/// The portfolio PBS solved at one step.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PortfolioStep {
    /// Backend that produced the weights (after any retries).
    pub backend: String,
    /// Its status, as the backend reported it.
    pub status: String,
    /// Iterations the backend used.
    pub iterations: usize,
    /// Solve time reported by the backend (seconds).
    pub solve_time: f64,
    /// Portfolio weights, one per candidate.
    pub weights: Vec<f64>,
    /// Trajectory means `mu` (calibrated).
    pub mu: Vec<f64>,
    /// Trajectory standard deviations `sigma` (horizon-scaled).
    pub sigma: Vec<f64>,
}

/// One solver failure and what was done about it. Never silent: every occurrence is recorded
/// here and logged.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SolverEvent {
    /// Backend that failed.
    pub backend: String,
    /// Its error.
    pub error: String,
    /// What happened next: "retry with <backend>", "fallback to top-b", "error".
    pub action: String,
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
    /// The portfolio (PBS only).
    pub portfolio: Option<PortfolioStep>,
    /// Solver failures at this step.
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

impl PlanDiagnostics {
    /// All solver failures of the plan.
    pub fn solver_events(&self) -> impl Iterator<Item = &SolverEvent> {
        self.steps.iter().flat_map(|s| s.solver_events.iter())
    }
}
