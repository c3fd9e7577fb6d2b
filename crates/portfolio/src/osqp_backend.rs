//! The OSQP (ADMM) backend.

use crate::clarabel_backend::hessian_upper_csc;
use crate::solution::from_raw_solution;
use crate::{Portfolio, PortfolioProblem, SolveError, SolveStatus};
use osqp::{CscMatrix, Problem, Settings, Status};
use std::borrow::Cow;
use std::time::Instant;

/// OSQP stands for "no bound" with a large finite number; `1e30` is what it treats as infinite.
const NO_BOUND: f64 = 1e30;

/// OSQP on `min w'Qw/2 - mu'w` s.t. `1 <= 1'w <= 1`, `0 <= w <= NO_BOUND`, with polishing so
/// that the active set it identifies is solved exactly.
#[derive(Debug, Clone, Copy)]
pub struct OsqpBackend {
    /// Absolute and relative ADMM tolerances.
    pub eps: f64,
    /// OSQP's `max_iter`.
    pub max_iterations: u32,
}

impl Default for OsqpBackend {
    fn default() -> Self {
        Self {
            eps: 1e-7,
            max_iterations: 20_000,
        }
    }
}

impl crate::QpBackend for OsqpBackend {
    fn name(&self) -> &'static str {
        "osqp"
    }

    fn solve(&self, problem: &PortfolioProblem) -> Result<Portfolio, SolveError> {
        let start = Instant::now();
        let n = problem.len();
        let (colptr, rows, vals) = hessian_upper_csc(problem);
        let p = CscMatrix {
            nrows: n,
            ncols: n,
            indptr: Cow::Owned(colptr),
            indices: Cow::Owned(rows),
            data: Cow::Owned(vals),
        };
        let q: Vec<f64> = problem.mu().iter().map(|m| -m).collect();
        // Row 0: the budget 1'w; rows 1..=n: w itself.
        let mut a_colptr = Vec::with_capacity(n + 1);
        let mut a_rows = Vec::with_capacity(2 * n);
        a_colptr.push(0);
        for j in 0..n {
            a_rows.extend([0, j + 1]);
            a_colptr.push(a_rows.len());
        }
        let a = CscMatrix {
            nrows: n + 1,
            ncols: n,
            indptr: Cow::Owned(a_colptr),
            indices: Cow::Owned(a_rows),
            data: Cow::Owned(vec![1.0; 2 * n]),
        };
        let mut lower = vec![0.0; n + 1];
        let mut upper = vec![NO_BOUND; n + 1];
        lower[0] = 1.0;
        upper[0] = 1.0;
        let settings = Settings::default()
            .verbose(false)
            .eps_abs(self.eps)
            .eps_rel(self.eps)
            .polishing(true)
            .max_iter(self.max_iterations);
        let mut solver =
            Problem::new(p, &q, a, &lower, &upper, &settings).map_err(|e| SolveError::Setup {
                backend: "osqp",
                reason: e.to_string(),
            })?;
        let result = solver.solve();
        let iterations = result.iter() as usize;
        let (status, x) = match &result {
            Status::Solved(s) => (SolveStatus::Solved, Some(s.x())),
            Status::SolvedInaccurate(_) => (SolveStatus::AlmostSolved, None),
            Status::MaxIterationsReached(_) => (SolveStatus::MaxIterations, None),
            Status::TimeLimitReached(_) => (SolveStatus::MaxTime, None),
            Status::PrimalInfeasible(_) | Status::PrimalInfeasibleInaccurate(_) => {
                (SolveStatus::PrimalInfeasible, None)
            }
            Status::DualInfeasible(_) | Status::DualInfeasibleInaccurate(_) => {
                (SolveStatus::DualInfeasible, None)
            }
            Status::NonConvex(_) => (SolveStatus::NonConvex, None),
            _ => (SolveStatus::Other, None),
        };
        let Some(x) = x else {
            return Err(SolveError::NotConverged {
                backend: "osqp",
                status,
                iterations,
            });
        };
        Ok(from_raw_solution(problem, x, status, iterations, start))
    }
}
