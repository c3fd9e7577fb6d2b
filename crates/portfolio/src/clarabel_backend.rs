//! The Clarabel (interior-point) backend.

use crate::solution::from_raw_solution;
use crate::{Portfolio, PortfolioProblem, SolveError, SolveStatus};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use std::time::Instant;

/// Clarabel on `min w'Qw/2 - mu'w` s.t. `1'w = 1` (zero cone), `w >= 0` (nonnegative cone).
///
/// `Q` is dense (similarity matrices are), so the cost grows like `N^3`: this backend is the
/// independent reference, not the one to decode with.
#[derive(Debug, Clone, Copy)]
pub struct ClarabelBackend {
    /// Clarabel's `max_iter`.
    pub max_iterations: u32,
}

impl Default for ClarabelBackend {
    fn default() -> Self {
        Self {
            max_iterations: 200,
        }
    }
}

/// Upper triangle of `Q = 2(delta Sigma + alpha I)` in CSC form (column pointers, rows,
/// values), shared by the Clarabel and OSQP backends; exact zeros off the diagonal are left
/// out.
pub(crate) fn hessian_upper_csc(p: &PortfolioProblem) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
    let n = p.len();
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rows = Vec::with_capacity(n * (n + 1) / 2);
    let mut vals = Vec::with_capacity(n * (n + 1) / 2);
    colptr.push(0);
    for j in 0..n {
        for i in 0..=j {
            let q = p.hessian_entry(i, j);
            if q != 0.0 || i == j {
                rows.push(i);
                vals.push(q);
            }
        }
        colptr.push(rows.len());
    }
    (colptr, rows, vals)
}

impl crate::QpBackend for ClarabelBackend {
    fn name(&self) -> &'static str {
        "clarabel"
    }

    fn solve(&self, problem: &PortfolioProblem) -> Result<Portfolio, SolveError> {
        let start = Instant::now();
        let n = problem.len();
        let setup = |reason: String| SolveError::Setup {
            backend: "clarabel",
            reason,
        };
        let (colptr, rows, vals) = hessian_upper_csc(problem);
        let p = CscMatrix::new(n, n, colptr, rows, vals);
        let q: Vec<f64> = problem.mu().iter().map(|m| -m).collect();
        // Row 0: 1'w + s0 = 1, s0 in {0}; rows 1..=n: -w + s = 0, s >= 0.
        let mut a_colptr = Vec::with_capacity(n + 1);
        let mut a_rows = Vec::with_capacity(2 * n);
        let mut a_vals = Vec::with_capacity(2 * n);
        a_colptr.push(0);
        for j in 0..n {
            a_rows.extend([0, j + 1]);
            a_vals.extend([1.0, -1.0]);
            a_colptr.push(a_rows.len());
        }
        let a = CscMatrix::new(n + 1, n, a_colptr, a_rows, a_vals);
        let mut b = vec![0.0; n + 1];
        b[0] = 1.0;
        let cones = [
            SupportedConeT::ZeroConeT(1),
            SupportedConeT::NonnegativeConeT(n),
        ];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(self.max_iterations)
            .build()
            .map_err(|e| setup(e.to_string()))?;
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| setup(e.to_string()))?;
        solver.solve();
        let sol = &solver.solution;
        let iterations = sol.iterations as usize;
        let status = map_status(sol.status);
        if status != SolveStatus::Solved {
            return Err(SolveError::NotConverged {
                backend: "clarabel",
                status,
                iterations,
            });
        }
        Ok(from_raw_solution(
            problem, &sol.x, status, iterations, start,
        ))
    }
}

fn map_status(s: SolverStatus) -> SolveStatus {
    match s {
        SolverStatus::Solved => SolveStatus::Solved,
        SolverStatus::AlmostSolved => SolveStatus::AlmostSolved,
        SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
            SolveStatus::PrimalInfeasible
        }
        SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => {
            SolveStatus::DualInfeasible
        }
        SolverStatus::MaxIterations => SolveStatus::MaxIterations,
        SolverStatus::MaxTime => SolveStatus::MaxTime,
        SolverStatus::NumericalError => SolveStatus::NumericalError,
        SolverStatus::InsufficientProgress => SolveStatus::InsufficientProgress,
        SolverStatus::Unsolved | SolverStatus::CallbackTerminated => SolveStatus::Other,
    }
}
