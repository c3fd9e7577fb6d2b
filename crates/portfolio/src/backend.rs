//! The seam between the portfolio problem and the solvers, and the names configs use.

use crate::{ClarabelBackend, NativeBackend, OsqpBackend, Portfolio, PortfolioProblem, SolveError};
use std::fmt;
use std::str::FromStr;

/// A solver for [`PortfolioProblem`]s.
///
/// Backends are interchangeable by design (the experiments compare them), so they all
/// return the same [`Portfolio`] and report failure as a typed [`SolveError`], never by
/// quietly retrying with something else.
pub trait QpBackend: Send + Sync {
    /// Short stable name, as used in configs and result records.
    fn name(&self) -> &'static str;
    /// Solves `problem`; returns a portfolio only when the backend reports an optimum.
    fn solve(&self, problem: &PortfolioProblem) -> Result<Portfolio, SolveError>;
}

/// Which backend to use: the value TOML configs name (`"native"`, `"clarabel"`, `"osqp"`).
#[derive(serde::Deserialize, serde::Serialize, Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// The exact active-set solver of this crate (fast; the default for decoding).
    Native,
    /// Clarabel, an interior-point conic solver.
    Clarabel,
    /// OSQP, an ADMM solver (with solution polishing).
    Osqp,
}

impl BackendKind {
    /// Every backend, for sweeps and cross-checks.
    pub const ALL: [BackendKind; 3] = [
        BackendKind::Native,
        BackendKind::Clarabel,
        BackendKind::Osqp,
    ];

    /// The backend with its default settings.
    pub fn build(self) -> Box<dyn QpBackend> {
        match self {
            BackendKind::Native => Box::new(NativeBackend::default()),
            BackendKind::Clarabel => Box::new(ClarabelBackend::default()),
            BackendKind::Osqp => Box::new(OsqpBackend::default()),
        }
    }

    /// The config name of this backend.
    pub fn name(self) -> &'static str {
        match self {
            BackendKind::Native => "native",
            BackendKind::Clarabel => "clarabel",
            BackendKind::Osqp => "osqp",
        }
    }
}

impl fmt::Display for BackendKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A backend name that is not one of `native`, `clarabel`, `osqp`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown QP backend {0:?}; expected one of \"native\", \"clarabel\", \"osqp\"")]
pub struct UnknownBackend(pub String);

impl FromStr for BackendKind {
    type Err = UnknownBackend;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        BackendKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownBackend(s.to_string()))
    }
}
