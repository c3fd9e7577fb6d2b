//! The mean-variance portfolio problem that Portfolio Beam Search solves at every step.
//!
//! ```text
//! minimize   delta * w' Sigma w  +  alpha * w' w  -  mu' w
//! subject to sum(w) = 1,  w >= 0,          Sigma = U S U,  U = diag(u)
//! ```
//!
//! The paper (Elbaz & Salzman 2025, Eq. 1) prints `max w'mu - delta w'Sigma w + alpha w'w`.
//! With that sign the objective is not concave as soon as `alpha > delta * lambda_min(Sigma)`,
//! which holds on essentially every real instance, and a maximiser then piles weight onto few
//! candidates: the opposite of the paper's own description of alpha as the term that removes
//! negligible weights. The problem above is the standard L2-regularised mean-variance
//! portfolio; it is strictly convex for `alpha > 0`, which is what lets every backend here
//! certify its answer. See `docs/portfolio.md`.

use crate::{ProblemError, SimilarityTracker};
use ndarray::Array2;

/// Relative tolerance for the symmetry and unit-diagonal checks on the similarity matrix:
/// matrices built in floating point from other sources may carry rounding noise.
const SIMILARITY_TOL: f64 = 1e-12;

/// A validated portfolio problem over `N` candidates.
///
/// Construction checks every input once, so backends can assume finite data of consistent
/// size and never need to re-validate on the hot path.
#[derive(Debug, Clone, PartialEq)]
pub struct PortfolioProblem {
    mu: Vec<f64>,
    u: Vec<f64>,
    /// Row-major `N x N` similarity, kept contiguous so solvers can stream its rows.
    s: Vec<f64>,
    delta: f64,
    alpha: f64,
}

impl PortfolioProblem {
    /// Validates and builds a problem from expected returns `mu`, standard deviations `u`,
    /// a similarity (correlation) matrix `S`, risk aversion `delta` and L2 weight `alpha`.
    ///
    /// `S` must be symmetric with unit diagonal and entries in `[-1, 1]`. It should also be
    /// positive semidefinite (simple matching matrices always are); that is not checked
    /// because it costs a factorisation, and without it the problem is not convex.
    pub fn new(
        mu: Vec<f64>,
        u: Vec<f64>,
        similarity: Array2<f64>,
        delta: f64,
        alpha: f64,
    ) -> Result<Self, ProblemError> {
        Self::build(mu, u, similarity, delta, alpha, true)
    }

    /// The problem over a [`SimilarityTracker`]'s population, its simple matching matrix
    /// written into `buffer` (reused from step to step: [`Self::into_similarity`] gives it
    /// back), with [`Self::new`]'s checks of `mu`, `u`, `delta`, `alpha` and the sizes. The
    /// matrix itself is not scanned again: the tracker's integer counts make it exactly
    /// symmetric with entries in `[0, 1]` and a unit diagonal to rounding (debug builds check
    /// it anyway). PBS builds one of these at every pruning step.
    pub fn from_tracker(
        mu: Vec<f64>,
        u: Vec<f64>,
        tracker: &SimilarityTracker,
        mut buffer: Array2<f64>,
        delta: f64,
        alpha: f64,
    ) -> Result<Self, ProblemError> {
        tracker.matrix_into(&mut buffer);
        let problem = Self::build(mu, u, buffer, delta, alpha, false)?;
        debug_assert!(check_similarity(&problem.s, problem.len()).is_ok());
        Ok(problem)
    }

    fn build(
        mu: Vec<f64>,
        u: Vec<f64>,
        similarity: Array2<f64>,
        delta: f64,
        alpha: f64,
        check: bool,
    ) -> Result<Self, ProblemError> {
        let n = mu.len();
        let (rows, cols) = similarity.dim();
        if n == 0 {
            return Err(ProblemError::Empty);
        }
        if u.len() != n || rows != n || cols != n {
            return Err(ProblemError::SizeMismatch {
                mu: n,
                u: u.len(),
                rows,
                cols,
            });
        }
        if let Some((index, &value)) = mu.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(ProblemError::NonFiniteMu { index, value });
        }
        if let Some((index, &value)) = u.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(ProblemError::NonFiniteStd { index, value });
        }
        if let Some((index, &value)) = u.iter().enumerate().find(|(_, v)| **v < 0.0) {
            return Err(ProblemError::NegativeStd { index, value });
        }
        if !(delta.is_finite() && delta >= 0.0) {
            return Err(ProblemError::InvalidDelta(delta));
        }
        if !(alpha.is_finite() && alpha >= 0.0) {
            return Err(ProblemError::InvalidAlpha(alpha));
        }
        // Take the buffer as is when it is already row-major (the usual case): no N^2 copy.
        let s = if similarity.is_standard_layout() {
            let (data, offset) = similarity.into_raw_vec_and_offset();
            match offset {
                Some(0) if data.len() == n * n => data,
                Some(o) => data
                    .get(o..o + n * n)
                    .map(<[f64]>::to_vec)
                    .unwrap_or_default(),
                None => Vec::new(),
            }
        } else {
            similarity.iter().copied().collect()
        };
        if s.len() != n * n {
            // Not reachable for an owned n x n array; checked rather than assumed.
            return Err(ProblemError::SizeMismatch {
                mu: n,
                u: n,
                rows: s.len() / n,
                cols: n,
            });
        }
        if check {
            check_similarity(&s, n)?;
        }
        Ok(Self {
            mu,
            u,
            s,
            delta,
            alpha,
        })
    }

    /// Number of candidates `N`.
    pub fn len(&self) -> usize {
        self.mu.len()
    }

    /// Always false: a problem has at least one candidate (construction rejects `N = 0`).
    pub fn is_empty(&self) -> bool {
        self.mu.is_empty()
    }

    /// Expected returns, one per candidate.
    pub fn mu(&self) -> &[f64] {
        &self.mu
    }

    /// Standard deviations (the diagonal of `U`), one per candidate.
    pub fn u(&self) -> &[f64] {
        &self.u
    }

    /// Risk aversion: the weight of the variance term.
    pub fn delta(&self) -> f64 {
        self.delta
    }

    /// L2 weight: pushes the solution towards uniform weights.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// Row `i` of the similarity matrix, contiguous.
    pub fn similarity_row(&self, i: usize) -> &[f64] {
        let n = self.len();
        &self.s[i * n..(i + 1) * n]
    }

    /// The similarity matrix `S` (a copy).
    pub fn similarity(&self) -> Array2<f64> {
        let n = self.len();
        Array2::from_shape_fn((n, n), |(i, j)| self.s[i * n + j])
    }

    /// Gives the similarity matrix back (without copying), e.g. to refill it with
    /// [`crate::SimilarityTracker::matrix_into`] at the next decoding step.
    pub fn into_similarity(self) -> Array2<f64> {
        let n = self.len();
        Array2::from_shape_vec((n, n), self.s).unwrap_or_else(|_| Array2::zeros((0, 0)))
    }

    /// The covariance `Sigma = U S U`.
    pub fn covariance(&self) -> Array2<f64> {
        let n = self.len();
        Array2::from_shape_fn((n, n), |(i, j)| self.u[i] * self.u[j] * self.s[i * n + j])
    }

    /// Entry `(i, j)` of the Hessian `Q = 2 (delta Sigma + alpha I)`; the objective is
    /// `w'Qw/2 - mu'w`, the form QP solvers take.
    pub fn hessian_entry(&self, i: usize, j: usize) -> f64 {
        let n = self.len();
        let mut q = 2.0 * self.delta * self.u[i] * self.u[j] * self.s[i * n + j];
        if i == j {
            q += 2.0 * self.alpha;
        }
        q
    }

    /// The objective `delta w'Sigma w + alpha w'w - mu'w` at `w` (any `w` of length `N`).
    ///
    /// Costs `O(k^2)` for `k` nonzero weights: portfolios are sparse, and this runs after
    /// every solve.
    pub fn objective(&self, w: &[f64]) -> f64 {
        let n = self.len();
        let (nz, v) = self.scaled_support(w);
        let mut quad = 0.0;
        for (&a, &va) in nz.iter().zip(&v) {
            let row = &self.s[a * n..(a + 1) * n];
            quad += va * nz.iter().zip(&v).map(|(&b, vb)| row[b] * vb).sum::<f64>();
        }
        let l2: f64 = w.iter().map(|x| x * x).sum();
        let lin: f64 = w.iter().zip(&self.mu).map(|(w, m)| w * m).sum();
        self.delta * quad + self.alpha * l2 - lin
    }

    /// The gradient `Q w - mu` of the objective at `w`, in `O(N k)` for `k` nonzero weights.
    pub fn gradient(&self, w: &[f64]) -> Vec<f64> {
        let n = self.len();
        let (nz, v) = self.scaled_support(w);
        // S is symmetric, so S w~ is a sum of the rows of the support: contiguous streams.
        let mut acc = vec![0.0; n];
        for (&a, &va) in nz.iter().zip(&v) {
            for (acc, s) in acc.iter_mut().zip(&self.s[a * n..(a + 1) * n]) {
                *acc += va * s;
            }
        }
        (0..n)
            .map(|i| 2.0 * self.delta * self.u[i] * acc[i] + 2.0 * self.alpha * w[i] - self.mu[i])
            .collect()
    }

    /// Indices of the nonzero weights and `u_i w_i` there.
    fn scaled_support(&self, w: &[f64]) -> (Vec<usize>, Vec<f64>) {
        w.iter()
            .zip(&self.u)
            .enumerate()
            .filter(|(_, (w, _))| **w != 0.0)
            .map(|(i, (w, u))| (i, w * u))
            .unzip()
    }

    /// The KKT certificate of `w`, computed the same way for every backend so that their
    /// results compare.
    ///
    /// With `g = Q w - mu` and the simplex multiplier `nu` estimated as the `w`-weighted mean
    /// of `g` (exact at an optimum, where `g_i = nu` on the support), the optimality
    /// conditions are: stationarity on the support (`g_i = nu` where `w_i > 0`), dual
    /// feasibility off it (`g_i >= nu` where `w_i = 0`), primal feasibility (`w >= 0`,
    /// `sum w = 1`). The first three are exactly `min(w_i, g_i - nu) = 0`, which needs no
    /// threshold to decide what "on the support" means, so an interior-point answer with
    /// `w_i = 1e-9` is judged fairly. The residual is the largest violation.
    pub fn kkt(&self, w: &[f64]) -> Kkt {
        let g = self.gradient(w);
        let mass: f64 = w.iter().map(|x| x.max(0.0)).sum();
        let nu = if mass > 0.0 {
            w.iter().zip(&g).map(|(w, g)| w.max(0.0) * g).sum::<f64>() / mass
        } else {
            g.iter().copied().fold(f64::INFINITY, f64::min)
        };
        let primal = (w.iter().sum::<f64>() - 1.0).abs();
        let complementarity = w
            .iter()
            .zip(&g)
            .map(|(w, g)| w.min(g - nu).abs())
            .fold(0.0, f64::max);
        Kkt {
            multiplier: nu,
            primal,
            complementarity,
            residual: primal.max(complementarity),
        }
    }

    /// Shorthand for `self.kkt(w).residual`.
    pub fn kkt_residual(&self, w: &[f64]) -> f64 {
        self.kkt(w).residual
    }
}

/// A KKT optimality certificate for a candidate solution (see [`PortfolioProblem::kkt`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kkt {
    /// Estimated multiplier of `sum w = 1`.
    pub multiplier: f64,
    /// `|sum w - 1|`.
    pub primal: f64,
    /// `max_i |min(w_i, g_i - nu)|`: stationarity, dual feasibility and `w >= 0` together.
    pub complementarity: f64,
    /// The larger of the two: zero exactly at an optimum.
    pub residual: f64,
}

/// Checks `S` (row-major `n x n`): finite entries in `[-1, 1]`, unit diagonal, symmetric, all
/// within [`SIMILARITY_TOL`]. A first pass over the buffer (and over 32 x 32 tiles for the
/// symmetry, so the mirrored reads stay in cache) only decides whether all is well; when it is
/// not, [`first_similarity_error`] names the first offending entry in the documented order.
fn check_similarity(s: &[f64], n: usize) -> Result<(), ProblemError> {
    let entries_ok = s.iter().all(|v| v.abs() <= 1.0 + SIMILARITY_TOL);
    let diagonal_ok = (0..n).all(|i| (s[i * n + i] - 1.0).abs() <= SIMILARITY_TOL);
    if entries_ok && diagonal_ok && is_symmetric(s, n) {
        return Ok(());
    }
    match first_similarity_error(s, n) {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Whether `|S_ij - S_ji| <= SIMILARITY_TOL` for every pair, tile by tile.
fn is_symmetric(s: &[f64], n: usize) -> bool {
    const TILE: usize = 32;
    for bi in (0..n).step_by(TILE) {
        for bj in (bi..n).step_by(TILE) {
            for i in bi..(bi + TILE).min(n) {
                let (from, to) = (bj.max(i + 1), (bj + TILE).min(n));
                for j in from..to {
                    if (s[i * n + j] - s[j * n + i]).abs() > SIMILARITY_TOL {
                        return false;
                    }
                }
            }
        }
    }
    true
}

/// The first problem of `S` in the order the checks are documented: the entries row-major (a
/// non-finite one, then one outside `[-1, 1]`), then row by row its diagonal entry and its
/// upper-triangle entries against their mirrors. `None` when there is none.
fn first_similarity_error(s: &[f64], n: usize) -> Option<ProblemError> {
    for (k, &value) in s.iter().enumerate() {
        let (row, col) = (k / n, k % n);
        if !value.is_finite() {
            return Some(ProblemError::NonFiniteSimilarity { row, col, value });
        }
        if value.abs() > 1.0 + SIMILARITY_TOL {
            return Some(ProblemError::SimilarityOutOfRange { row, col, value });
        }
    }
    for i in 0..n {
        let d = s[i * n + i];
        if (d - 1.0).abs() > SIMILARITY_TOL {
            return Some(ProblemError::NotUnitDiagonal { index: i, value: d });
        }
        for j in (i + 1)..n {
            let (upper, lower) = (s[i * n + j], s[j * n + i]);
            if (upper - lower).abs() > SIMILARITY_TOL {
                return Some(ProblemError::NotSymmetric {
                    row: i,
                    col: j,
                    upper,
                    lower,
                });
            }
        }
    }
    None
}
