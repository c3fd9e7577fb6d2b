//! What a caller records about its solves: the status of each accepted solve, and every failed
//! one with what the caller did next. Typed and serializable, so experiment records keep them
//! as data rather than as messages.

use serde::{Deserialize, Serialize};

use crate::{SolveError, SolveStatus};

/// Why a solve gave no usable portfolio.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SolveFailure {
    /// The backend could not set the problem up.
    Setup {
        /// The backend's own description.
        reason: String,
    },
    /// The backend ran but did not reach an optimal solution.
    NotConverged {
        /// Its final status.
        status: SolveStatus,
        /// Iterations performed.
        iterations: usize,
    },
    /// The backend returned weights that are non-finite or negative.
    InvalidWeights,
}

impl From<&SolveError> for SolveFailure {
    fn from(e: &SolveError) -> Self {
        match e {
            SolveError::Setup { reason, .. } => SolveFailure::Setup {
                reason: reason.clone(),
            },
            SolveError::NotConverged {
                status, iterations, ..
            } => SolveFailure::NotConverged {
                status: *status,
                iterations: *iterations,
            },
        }
    }
}

impl std::fmt::Display for SolveFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SolveFailure::Setup { reason } => write!(f, "setup failed: {reason}"),
            SolveFailure::NotConverged { status, iterations } => write!(
                f,
                "did not converge (status {status:?} after {iterations} iterations)"
            ),
            SolveFailure::InvalidWeights => f.write_str("returned non-finite or negative weights"),
        }
    }
}

/// What the caller did after a failed solve.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Recovery {
    /// Tried the next backend of its chain.
    Retry {
        /// That backend's name.
        backend: String,
    },
    /// Fell back to a rule that needs no solve (PBS: TT's top-b prune for that step).
    Fallback {
        /// The rule, e.g. `top_b`.
        rule: String,
    },
    /// Stopped with an error.
    Stop,
}

impl std::fmt::Display for Recovery {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Recovery::Retry { backend } => write!(f, "retry with {backend}"),
            Recovery::Fallback { rule } => write!(f, "fallback to {rule}"),
            Recovery::Stop => f.write_str("error"),
        }
    }
}

/// One failed solve: which backend, why, and what happened next.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolverEvent {
    /// The backend that failed.
    pub backend: String,
    /// Why.
    pub failure: SolveFailure,
    /// What the caller did next.
    pub recovery: Recovery,
}

/// An accepted solve: which backend and how it ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolveReport {
    /// The backend whose weights were used.
    pub backend: String,
    /// Its status.
    pub status: SolveStatus,
    /// Iterations it used.
    pub iterations: usize,
    /// Solve time it reported (seconds).
    pub solve_time: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_serialize_as_tagged_data() {
        // Compared against the JSON a record reader expects: tags, not messages.
        let e = SolverEvent {
            backend: "native".into(),
            failure: SolveFailure::NotConverged {
                status: SolveStatus::MaxIterations,
                iterations: 50,
            },
            recovery: Recovery::Retry {
                backend: "osqp".into(),
            },
        };
        let json = serde_json::to_string(&e).unwrap();
        assert_eq!(
            json,
            r#"{"backend":"native","failure":{"kind":"not_converged","status":"max_iterations","iterations":50},"recovery":{"kind":"retry","backend":"osqp"}}"#
        );
        assert_eq!(serde_json::from_str::<SolverEvent>(&json).unwrap(), e);
    }
}
