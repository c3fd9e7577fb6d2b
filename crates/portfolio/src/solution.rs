//! What every backend returns: one solution type, so decoders and experiments never care
//! which solver produced the weights.

use std::time::Duration;

/// Final status of a solve, mapped from each backend's own status enum.
///
/// Only [`SolveStatus::Solved`] comes back inside a [`Portfolio`]; every other status is
/// returned as [`crate::SolveError::NotConverged`].
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum SolveStatus {
    /// Optimal to the backend's tolerances.
    Solved,
    /// Clarabel `AlmostSolved` / OSQP `SolvedInaccurate`: reduced accuracy, not accepted.
    AlmostSolved,
    /// Iteration limit reached.
    MaxIterations,
    /// Time limit reached.
    MaxTime,
    /// The backend claims the problem is primal infeasible (impossible for a simplex, so a
    /// numerical failure in practice).
    PrimalInfeasible,
    /// The backend claims the problem is unbounded (impossible for a simplex).
    DualInfeasible,
    /// The backend found the problem non-convex (OSQP checks this at setup).
    NonConvex,
    /// Numerical breakdown (e.g. a factorisation failed).
    NumericalError,
    /// Clarabel stopped because it made no further progress.
    InsufficientProgress,
    /// Any other backend status (e.g. a user callback ended the solve).
    Other,
}

/// The weights chosen for the candidates, with the evidence of how they were obtained.
#[derive(Debug, Clone, PartialEq)]
pub struct Portfolio {
    /// One weight per candidate, on the simplex (`w >= 0`, `sum w = 1`). Backends that work
    /// to a tolerance may leave entries like `-1e-10`; those are clipped to zero and the
    /// weights renormalised before they are returned, and everything below is computed on
    /// the returned weights.
    pub weights: Vec<f64>,
    /// `delta w'Sigma w + alpha w'w - mu'w` at `weights`.
    pub objective: f64,
    /// Always [`SolveStatus::Solved`] for a returned portfolio; kept so records carry it.
    pub status: SolveStatus,
    /// Iterations reported by the backend (active-set changes for the native solver).
    pub iterations: usize,
    /// Wall time of the whole solve, including the backend's setup.
    pub solve_time: Duration,
    /// [`crate::PortfolioProblem::kkt_residual`] at `weights`, identical for all backends.
    pub kkt_residual: f64,
}

/// Clips tolerance-level negatives to zero and rescales to unit sum, so the weights are a
/// probability vector a sampler can use directly.
pub(crate) fn clean_weights(x: &[f64]) -> Vec<f64> {
    let mut w: Vec<f64> = x.iter().map(|v| v.max(0.0)).collect();
    let total: f64 = w.iter().sum();
    if total > 0.0 {
        w.iter_mut().for_each(|v| *v /= total);
    }
    w
}

/// The portfolio a tolerance-based backend returns for its raw solution `x`: cleaned weights,
/// with objective and KKT residual computed on them (the same way for every backend).
pub(crate) fn from_raw_solution(
    problem: &crate::PortfolioProblem,
    x: &[f64],
    status: SolveStatus,
    iterations: usize,
    start: std::time::Instant,
) -> Portfolio {
    let weights = clean_weights(x);
    Portfolio {
        objective: problem.objective(&weights),
        kkt_residual: problem.kkt_residual(&weights),
        weights,
        status,
        iterations,
        solve_time: start.elapsed(),
    }
}
