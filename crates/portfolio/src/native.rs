//! An exact primal active-set solver for the portfolio QP on the simplex.
//!
//! On a support set `F` the equality-constrained problem has the closed form
//! `w_F = Q_FF^{-1}(mu_F + nu 1)`, `nu = (1 - 1'Q_FF^{-1}mu_F) / 1'Q_FF^{-1}1`, so the solver
//! only keeps a Cholesky factor of `Q_FF`, extended by one row when a candidate enters the
//! support and downdated (Givens rotations) when one leaves. Each solve is then `O(|F|^2)`
//! and the price check on the off-support candidates streams `|F|` rows of `S`. Answers are
//! exact up to rounding (KKT residuals around 1e-15 on typical instances), unlike the
//! tolerance-based backends.
//!
//! The factor is taken of `Q + rho 11'` instead of `Q`: on the simplex `(1'w)^2 = 1`, so the
//! objective only shifts by a constant, but the matrix stays positive definite on any support
//! where the restricted problem has a unique solution, even when `alpha = 0` and `Q` itself is
//! singular (`delta = 0`, zero standard deviations). Where the restricted problem is not
//! unique (duplicate candidates with `alpha = 0`), a new candidate has a zero pivot; the solver
//! then moves along the zero-curvature direction, which decreases the objective linearly,
//! until a support weight reaches zero, and swaps the two.

use crate::{Portfolio, PortfolioProblem, SolveError, SolveStatus};
use std::sync::Mutex;
use std::time::Instant;

/// Relative size below which a new Cholesky pivot counts as zero (see module docs).
const PIVOT_TOL: f64 = 1e-11;
/// Optimality tolerance on reduced costs, relative to the problem's scale.
const PRICE_TOL: f64 = 1e-13;

/// The native backend. Holds a reusable workspace so repeated solves (one per decoding step)
/// do not allocate; concurrent solves on one instance each get a private workspace.
#[derive(Debug)]
pub struct NativeBackend {
    max_iterations: Option<usize>,
    workspace: Mutex<Workspace>,
}

impl Default for NativeBackend {
    fn default() -> Self {
        Self {
            max_iterations: None,
            workspace: Mutex::new(Workspace::default()),
        }
    }
}

impl NativeBackend {
    /// Caps the number of active-set changes (default `10 N + 100`, far above the `~|F|`
    /// a solve normally takes); reaching the cap is reported as `MaxIterations`.
    pub fn with_max_iterations(mut self, max_iterations: usize) -> Self {
        self.max_iterations = Some(max_iterations);
        self
    }
}

impl crate::QpBackend for NativeBackend {
    fn name(&self) -> &'static str {
        "native"
    }

    fn solve(&self, problem: &PortfolioProblem) -> Result<Portfolio, SolveError> {
        let start = Instant::now();
        let n = problem.len();
        let max_iter = self.max_iterations.unwrap_or(10 * n + 100);
        let (weights, iterations) = match self.workspace.try_lock() {
            Ok(mut ws) => ws.solve(problem, max_iter)?,
            Err(_) => Workspace::default().solve(problem, max_iter)?,
        };
        let objective = problem.objective(&weights);
        let kkt_residual = problem.kkt_residual(&weights);
        let solve_time = start.elapsed();
        tracing::trace!(
            n,
            iterations,
            ?solve_time,
            kkt_residual,
            "native portfolio solve"
        );
        Ok(Portfolio {
            weights,
            objective,
            status: SolveStatus::Solved,
            iterations,
            solve_time,
            kkt_residual,
        })
    }
}

/// Buffers of one solve, kept between solves.
#[derive(Debug, Default)]
struct Workspace {
    /// Lower Cholesky factor of `Qt_FF`, row-major with row stride `n`.
    l: Vec<f64>,
    /// Support, in factor order.
    support: Vec<usize>,
    in_support: Vec<bool>,
    /// Current feasible point (full length).
    w: Vec<f64>,
    /// Solutions of `Qt_FF a = mu_F` and `Qt_FF b = 1`, then the EQP point.
    a: Vec<f64>,
    b: Vec<f64>,
    /// The forward halves `L^{-1} (mu_F - shift)` and `L^{-1} 1` of those solves. A factor row
    /// depends only on the rows above it, so after a candidate enters only its new row is
    /// solved, and after a removal only the rows from the removed position on: the same
    /// arithmetic as a full forward solve, so the same bits.
    ya: Vec<f64>,
    yb: Vec<f64>,
    /// How many leading entries of `ya` and `yb` hold for the current factor.
    y_valid: usize,
    /// The shift `ya` was solved with (a new one invalidates all of `ya`).
    y_shift: f64,
    target: Vec<f64>,
    /// Scratch of support length.
    col: Vec<f64>,
    /// `S_{:,F} (u_F * w_F)`, full length.
    acc: Vec<f64>,
    /// Reduced costs at zero weight, full length.
    reduced: Vec<f64>,
}

/// The data the solver reads, with `rho` of `Qt = Q + rho 11'`.
struct Data<'a> {
    p: &'a PortfolioProblem,
    n: usize,
    rho: f64,
    two_delta: f64,
    two_alpha: f64,
    /// Largest diagonal entry of `Q`.
    max_diag: f64,
}

impl<'a> Data<'a> {
    fn new(p: &'a PortfolioProblem) -> Self {
        let two_delta = 2.0 * p.delta();
        let two_alpha = 2.0 * p.alpha();
        let max_diag = p
            .u()
            .iter()
            .map(|ui| two_delta * ui * ui + two_alpha)
            .fold(0.0, f64::max);
        // Any rho > 0 is exact; the largest diagonal keeps the factor's scale that of Q.
        let rho = if max_diag > 0.0 { max_diag } else { 1.0 };
        Self {
            p,
            n: p.len(),
            rho,
            two_delta,
            two_alpha,
            max_diag,
        }
    }

    fn qt(&self, i: usize, j: usize) -> f64 {
        let u = self.p.u();
        let mut q = self.two_delta * u[i] * u[j] * self.p.similarity_row(i)[j] + self.rho;
        if i == j {
            q += self.two_alpha;
        }
        q
    }
}

impl Workspace {
    fn reset(&mut self, n: usize) {
        self.l.resize(n * n, 0.0);
        self.support.clear();
        self.in_support.clear();
        self.in_support.resize(n, false);
        self.w.clear();
        self.w.resize(n, 0.0);
        for v in [
            &mut self.a,
            &mut self.b,
            &mut self.ya,
            &mut self.yb,
            &mut self.target,
            &mut self.col,
        ] {
            v.clear();
        }
        self.y_valid = 0;
        self.acc.clear();
        self.acc.resize(n, 0.0);
    }

    fn solve(
        &mut self,
        problem: &PortfolioProblem,
        max_iter: usize,
    ) -> Result<(Vec<f64>, usize), SolveError> {
        let n = problem.len();
        self.reset(n);
        let data = Data::new(problem);
        let (mu, u) = (problem.mu(), problem.u());
        let (two_delta, two_alpha, max_diag) = (data.two_delta, data.two_alpha, data.max_diag);
        let (mu_min, mu_max) = mu
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &m| {
                (lo.min(m), hi.max(m))
            });
        let tol = PRICE_TOL * ((mu_max - mu_min) + max_diag);

        // Start at the best vertex: f(e_i) = Q_ii / 2 - mu_i.
        let k0 = (0..n)
            .min_by(|&i, &j| {
                let fi = 0.5 * (two_delta * u[i] * u[i] + two_alpha) - mu[i];
                let fj = 0.5 * (two_delta * u[j] * u[j] + two_alpha) - mu[j];
                fi.total_cmp(&fj)
            })
            .unwrap_or(0);
        self.w[k0] = 1.0;
        self.support.push(k0);
        self.in_support[k0] = true;
        self.l[0] = data.qt(k0, k0).sqrt();

        let mut iterations = 0;
        loop {
            iterations += 1;
            if iterations > max_iter {
                return Err(not_converged(SolveStatus::MaxIterations, iterations - 1));
            }
            self.solve_equality(&data);
            let k = self.support.len();
            // Ratio test towards the equality-constrained optimum.
            let mut blocking: Option<(usize, f64)> = None;
            for m in 0..k {
                let (wm, tm) = (self.w[self.support[m]], self.target[m]);
                if tm < 0.0 {
                    let t = wm / (wm - tm);
                    if blocking.is_none_or(|(_, best)| t < best) {
                        blocking = Some((m, t));
                    }
                }
            }
            if let Some((p, t)) = blocking {
                for m in 0..k {
                    let i = self.support[m];
                    self.w[i] += t * (self.target[m] - self.w[i]);
                }
                self.w[self.support[p]] = 0.0;
                self.remove(p, n);
                continue;
            }
            for m in 0..k {
                self.w[self.support[m]] = self.target[m];
            }
            // Price the off-support candidates: reduced cost g_j - nu with g = Qt w - mu.
            let Some((j, reduced)) = self.most_negative_reduced_cost(&data) else {
                break;
            };
            if reduced >= -tol {
                break;
            }
            self.enter(&data, j)?;
        }
        // The support weights sum to one up to rounding; make it exact.
        let total: f64 = self.w.iter().sum();
        Ok((self.w.iter().map(|w| w / total).collect(), iterations))
    }

    /// Solves the equality-constrained problem on the support into `target`.
    fn solve_equality(&mut self, data: &Data<'_>) {
        let k = self.support.len();
        let n = data.n;
        let mu = data.p.mu();
        // Returns enter relative to the best one on the support: the budget constraint makes
        // that shift exact, and it avoids cancellation in `a + nu b` when `mu / Q` is large.
        let shift = self
            .support
            .iter()
            .map(|&i| mu[i])
            .fold(f64::NEG_INFINITY, f64::max);
        // `yb` does not depend on the shift; a new shift solves `ya` again from its first row.
        let from_b = self.y_valid;
        let from_a = if shift.to_bits() == self.y_shift.to_bits() {
            from_b
        } else {
            0
        };
        self.ya.truncate(from_a);
        self.ya
            .extend(self.support[from_a..].iter().map(|&i| mu[i] - shift));
        forward_rows(&self.l, n, from_a, k, &mut self.ya);
        self.yb.truncate(from_b);
        self.yb.resize(k, 1.0);
        forward_rows(&self.l, n, from_b, k, &mut self.yb);
        self.y_valid = k;
        self.y_shift = shift;
        self.a.clear();
        self.a.extend_from_slice(&self.ya);
        self.b.clear();
        self.b.extend_from_slice(&self.yb);
        backward_pair(&self.l, n, k, &mut self.a, &mut self.b);
        let sa: f64 = self.a.iter().sum();
        let sb: f64 = self.b.iter().sum();
        let nu = (1.0 - sa) / sb;
        self.target.clear();
        self.target
            .extend(self.a.iter().zip(&self.b).map(|(a, b)| a + nu * b));
    }

    /// The off-support candidate with the most negative reduced cost, if any is off support.
    fn most_negative_reduced_cost(&mut self, data: &Data<'_>) -> Option<(usize, f64)> {
        let n = data.n;
        let p = data.p;
        let u = p.u();
        let mu = p.mu();
        accumulate_rows(&mut self.acc, &self.support, u, &self.w, p);
        let mass: f64 = self.support.iter().map(|&i| self.w[i]).sum();
        let grad = |j: usize, acc: f64, w: f64| {
            data.two_delta * u[j] * acc + data.two_alpha * w + data.rho * mass - mu[j]
        };
        // nu from the support (all equal at the EQP point up to rounding): their mean.
        let k = self.support.len() as f64;
        let nu = self
            .support
            .iter()
            .map(|&i| grad(i, self.acc[i], self.w[i]))
            .sum::<f64>()
            / k;
        let terms = PriceTerms {
            two_delta: data.two_delta,
            two_alpha: data.two_alpha,
            rho_mass: data.rho * mass,
            nu,
        };
        self.reduced.resize(n, 0.0);
        reduced_costs(&mut self.reduced, &self.acc, u, mu, &terms);
        // The first smallest off-support entry, without a branch per candidate.
        let mut best = (usize::MAX, f64::INFINITY);
        for (j, (&r, &on)) in self.reduced.iter().zip(&self.in_support).enumerate() {
            let r = if on { f64::INFINITY } else { r };
            if r < best.1 {
                best = (j, r);
            }
        }
        (best.0 != usize::MAX).then_some(best)
    }

    /// Brings candidate `j` into the support (appending a Cholesky row), first swapping out
    /// support members along zero-curvature directions while its pivot is zero.
    fn enter(&mut self, data: &Data<'_>, j: usize) -> Result<(), SolveError> {
        let n = data.n;
        let qjj = data.qt(j, j);
        loop {
            let k = self.support.len();
            self.col.clear();
            self.col.extend(self.support.iter().map(|&i| data.qt(i, j)));
            forward(&self.l, n, k, &mut self.col);
            let pivot2 = qjj - self.col.iter().map(|x| x * x).sum::<f64>();
            if pivot2 > PIVOT_TOL * qjj {
                let row = k * n;
                self.l[row..row + k].copy_from_slice(&self.col);
                self.l[row + k] = pivot2.sqrt();
                self.support.push(j);
                self.in_support[j] = true;
                return Ok(());
            }
            // Zero curvature: d_F = -Qt_FF^{-1} Qt_Fj, d_j = 1 keeps Qt d = 0 and decreases
            // the objective at rate (g_j - nu); follow it until a support weight hits zero.
            backward(&self.l, n, k, &mut self.col);
            let mut blocking: Option<(usize, f64)> = None;
            for m in 0..k {
                let d = -self.col[m];
                if d < 0.0 {
                    let t = self.w[self.support[m]] / -d;
                    if blocking.is_none_or(|(_, best)| t < best) {
                        blocking = Some((m, t));
                    }
                }
            }
            let Some((p, t)) = blocking else {
                return Err(not_converged(SolveStatus::NumericalError, 0));
            };
            for m in 0..k {
                let i = self.support[m];
                self.w[i] = (self.w[i] - t * self.col[m]).max(0.0);
            }
            self.w[j] += t;
            self.w[self.support[p]] = 0.0;
            self.remove(p, n);
        }
    }

    /// Removes support position `p`, downdating the factor in place.
    fn remove(&mut self, p: usize, n: usize) {
        let k = self.support.len();
        let l = &mut self.l;
        // The removed column below the diagonal becomes a rank-one update of the trailing block.
        self.col.clear();
        self.col.extend((p + 1..k).map(|r| l[r * n + p]));
        for r in (p + 1)..k {
            let (src, dst) = (r * n, (r - 1) * n);
            for c in 0..p {
                l[dst + c] = l[src + c];
            }
            for c in (p + 1)..=r {
                l[dst + c - 1] = l[src + c];
            }
        }
        // Rank-one update of rows/cols p..k-1 (new numbering) with x = col.
        let x = &mut self.col;
        let m = k - 1;
        for c in p..m {
            let xc = x[c - p];
            let lcc = l[c * n + c];
            let r = lcc.hypot(xc);
            let (cos, sin) = (r / lcc, xc / lcc);
            l[c * n + c] = r;
            for i in (c + 1)..m {
                let lic = (l[i * n + c] + sin * x[i - p]) / cos;
                x[i - p] = cos * x[i - p] - sin * lic;
                l[i * n + c] = lic;
            }
        }
        let i = self.support.remove(p);
        self.in_support[i] = false;
        self.y_valid = self.y_valid.min(p);
    }
}

fn not_converged(status: SolveStatus, iterations: usize) -> SolveError {
    SolveError::NotConverged {
        backend: "native",
        status,
        iterations,
    }
}

wider_where_available! {
    /// `acc = S_{:,F} (u_F * w_F)`: the hottest loop of a solve, four lanes wide where the
    /// CPU has AVX instead of SSE2's two, with the same bits.
    fn accumulate_rows(
        acc: &mut [f64],
        support: &[usize],
        u: &[f64],
        w: &[f64],
        p: &PortfolioProblem,
    ) = accumulate_rows_portable, "avx"
}

/// Support rows added to `acc` in one pass over it.
const ACC_ROWS: usize = 8;

/// Every entry is `0 + v_0 s_0j + v_1 s_1j + ...` with `v_i = u_i w_i`, summed in support
/// order, as a row-by-row accumulation gives it; [`ACC_ROWS`] rows stream past together, so
/// `acc` is read and written once per group of rows, and every row is read front to back.
#[inline(always)]
fn accumulate_rows_portable(
    acc: &mut [f64],
    support: &[usize],
    u: &[f64],
    w: &[f64],
    p: &PortfolioProblem,
) {
    acc.fill(0.0);
    let n = acc.len();
    let mut groups = support.chunks_exact(ACC_ROWS);
    for g in &mut groups {
        let v: [f64; ACC_ROWS] = std::array::from_fn(|q| u[g[q]] * w[g[q]]);
        let r: [&[f64]; ACC_ROWS] = std::array::from_fn(|q| &p.similarity_row(g[q])[..n]);
        for j in 0..n {
            let mut x = acc[j];
            for q in 0..ACC_ROWS {
                x += v[q] * r[q][j];
            }
            acc[j] = x;
        }
    }
    for &i in groups.remainder() {
        let v = u[i] * w[i];
        for (a, s) in acc.iter_mut().zip(p.similarity_row(i)) {
            *a += v * s;
        }
    }
}

wider_where_available! {
    /// `out_j = (2 delta u_j acc_j + 2 alpha * 0 + rho * mass - mu_j) - nu`: the reduced cost of
    /// each candidate at zero weight, every entry by the same operations at any width.
    fn reduced_costs(out: &mut [f64], acc: &[f64], u: &[f64], mu: &[f64], c: &PriceTerms) =
        reduced_costs_portable, "avx"
}

/// The scalars of a reduced cost (see [`reduced_costs`]).
struct PriceTerms {
    two_delta: f64,
    two_alpha: f64,
    rho_mass: f64,
    nu: f64,
}

#[inline(always)]
fn reduced_costs_portable(out: &mut [f64], acc: &[f64], u: &[f64], mu: &[f64], c: &PriceTerms) {
    let zero = c.two_alpha * 0.0;
    for (((o, a), u), m) in out.iter_mut().zip(acc).zip(u).zip(mu) {
        *o = c.two_delta * u * a + zero + c.rho_mass - m - c.nu;
    }
}

/// Solves `L y = b` in place (L lower, row stride `n`, size `k`).
fn forward(l: &[f64], n: usize, k: usize, b: &mut [f64]) {
    forward_rows(l, n, 0, k, b);
}

/// Factor rows solved together by [`forward_rows`]: independent sums, so the adds of one
/// row do not wait for the previous add's latency.
const FORWARD_BLOCK: usize = 4;

/// Rows `from..k` of the forward solve `L y = b` in place, `b[..from]` already solved.
///
/// Row `r` is `b_r = (b_r - sum_{c<r} L_rc b_c) / L_rr`, its sum taken in column order.
/// [`FORWARD_BLOCK`] rows take their sums over the columns solved before the block together,
/// then each adds the block's own columns in order: the same operations, so the same bits, as
/// one row after the other.
fn forward_rows(l: &[f64], n: usize, from: usize, k: usize, b: &mut [f64]) {
    const Q: usize = FORWARD_BLOCK;
    let mut r = from;
    while r + Q <= k {
        let rows: [&[f64]; Q] = std::array::from_fn(|q| &l[(r + q) * n..(r + q) * n + r + q + 1]);
        let mut s = [-0.0f64; Q];
        for (c, &y) in b[..r].iter().enumerate() {
            for q in 0..Q {
                s[q] += rows[q][c] * y;
            }
        }
        for q in 0..Q {
            for c in r..r + q {
                s[q] += rows[q][c] * b[c];
            }
            b[r + q] = (b[r + q] - s[q]) / rows[q][r + q];
        }
        r += Q;
    }
    for r in r..k {
        let row = &l[r * n..r * n + r];
        let mut s = -0.0;
        for (a, y) in row.iter().zip(&b[..r]) {
            s += a * y;
        }
        b[r] = (b[r] - s) / l[r * n + r];
    }
}

wider_where_available! {
    /// [`backward`] for two right-hand sides at once: each factor row is read once, and each
    /// vector gets exactly the operations `backward` would give it (AVX where the CPU has it).
    fn backward_pair(l: &[f64], n: usize, k: usize, y1: &mut [f64], y2: &mut [f64]) =
        backward_pair_portable, "avx"
}

#[inline(always)]
fn backward_pair_portable(l: &[f64], n: usize, k: usize, y1: &mut [f64], y2: &mut [f64]) {
    for r in (0..k).rev() {
        let d = l[r * n + r];
        let (x1, x2) = (y1[r] / d, y2[r] / d);
        y1[r] = x1;
        y2[r] = x2;
        let row = &l[r * n..r * n + r];
        for ((a, b), lrc) in y1[..r].iter_mut().zip(y2[..r].iter_mut()).zip(row) {
            *a -= lrc * x1;
            *b -= lrc * x2;
        }
    }
}

/// Solves `L' x = y` in place.
fn backward(l: &[f64], n: usize, k: usize, y: &mut [f64]) {
    for r in (0..k).rev() {
        let xr = y[r] / l[r * n + r];
        y[r] = xr;
        let row = &l[r * n..r * n + r];
        for (yc, lrc) in y[..r].iter_mut().zip(row) {
            *yc -= lrc * xr;
        }
    }
}

#[cfg(test)]
mod tests {
    //! The factor updates and the zero-curvature swap, checked against fresh factorisations
    //! and the exact answers of constructed cases.
    use super::*;
    use ndarray::Array2;

    fn problem(n: usize, seed: u64, alpha: f64) -> PortfolioProblem {
        crate::instances::BeamTree {
            candidates: n,
            ..Default::default()
        }
        .problem(seed, 1.0, alpha)
        .unwrap()
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn the_blocked_accumulation_gives_the_row_by_row_bits() {
        // Against the plain row-by-row sum (`acc += u_i w_i S_i` for each support row in
        // order), at every width the CPU offers: each entry must keep its bits, on supports of
        // every size up to the whole set and lengths with and without a partial block.
        for n in [70, 64, 5] {
            let p = problem(n, 5, 0.1);
            let u = p.u().to_vec();
            let w: Vec<f64> = (0..n).map(|i| 1.0 / (1.0 + i as f64)).collect();
            for k in [1, 3, 8, 33, n] {
                let support: Vec<usize> = (0..k.min(n)).map(|m| (m * 37) % n).collect();
                let mut reference = vec![0.0; n];
                for &i in &support {
                    let v = u[i] * w[i];
                    for (a, s) in reference.iter_mut().zip(p.similarity_row(i)) {
                        *a += v * s;
                    }
                }
                let (mut fast, mut plain) = (vec![7.0; n], vec![-1.0; n]);
                accumulate_rows(&mut fast, &support, &u, &w, &p);
                accumulate_rows_portable(&mut plain, &support, &u, &w, &p);
                assert_eq!(bits(&fast), bits(&reference), "n {n}, support of {k}");
                assert_eq!(bits(&plain), bits(&reference), "n {n}, support of {k}");
            }
        }
    }

    #[test]
    fn the_reduced_costs_give_the_scalar_bits() {
        // Against the gradient formula one candidate at a time, as the pricing loop wrote it.
        let p = problem(37, 2, 0.1);
        let (u, mu) = (p.u(), p.mu());
        let acc: Vec<f64> = (0..37).map(|j| (j as f64 * 0.37).sin()).collect();
        let (two_delta, two_alpha, rho, mass, nu) = (2.0, 0.2, 1.7, 0.999_999_9, -0.31);
        let terms = PriceTerms {
            two_delta,
            two_alpha,
            rho_mass: rho * mass,
            nu,
        };
        let mut fast = vec![0.0; 37];
        reduced_costs(&mut fast, &acc, u, mu, &terms);
        let scalar: Vec<f64> = (0..37)
            .map(|j| two_delta * u[j] * acc[j] + two_alpha * 0.0 + rho * mass - mu[j] - nu)
            .collect();
        assert_eq!(bits(&fast), bits(&scalar));
    }

    /// Lower triangular, row stride `n`, entries of both signs with exact zeros and negative
    /// zeros among them (the signs of zero sums must survive too).
    fn triangle(n: usize, seed: u64) -> Vec<f64> {
        let mut l = vec![0.0; n * n];
        let mut x = seed;
        for r in 0..n {
            for c in 0..=r {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let v = ((x >> 11) as f64 / (1u64 << 53) as f64) - 0.5;
                l[r * n + c] = match x % 11 {
                    0 => 0.0,
                    1 => -0.0,
                    _ if r == c => 1.0 + v.abs(),
                    _ => v,
                };
            }
            if l[r * n + r] == 0.0 {
                l[r * n + r] = 1.5;
            }
        }
        l
    }

    #[test]
    fn the_blocked_forward_solve_gives_the_row_by_row_bits() {
        // Against the row-by-row forward solve (each row's sum by `Iterator::sum` in column
        // order), from every solved prefix, so partial blocks and tails are all crossed.
        fn reference(l: &[f64], n: usize, from: usize, k: usize, b: &mut [f64]) {
            for r in from..k {
                let row = &l[r * n..r * n + r];
                let s: f64 = row.iter().zip(&b[..r]).map(|(a, y)| a * y).sum();
                b[r] = (b[r] - s) / l[r * n + r];
            }
        }
        let n = 23;
        for seed in 0..4 {
            let l = triangle(n, seed);
            for k in [1, 4, 9, 23] {
                for from in 0..=k {
                    let rhs: Vec<f64> = (0..k)
                        .map(|i| match (i + seed as usize) % 5 {
                            0 => 0.0,
                            1 => -0.0,
                            _ => (i as f64 * 1.3).cos(),
                        })
                        .collect();
                    let (mut fast, mut slow) = (rhs.clone(), rhs.clone());
                    reference(&l, n, 0, from, &mut slow);
                    fast[..from].copy_from_slice(&slow[..from]);
                    forward_rows(&l, n, from, k, &mut fast);
                    reference(&l, n, from, k, &mut slow);
                    assert_eq!(bits(&fast), bits(&slow), "seed {seed}, rows {from}..{k}");
                }
            }
        }
    }

    #[test]
    fn the_avx_backward_pair_gives_the_portable_bits() {
        // Against the portable loop and against `backward` on each vector alone.
        let n = 19;
        let l = triangle(n, 7);
        let y1: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let y2: Vec<f64> = (0..n).map(|i| (i as f64 * 0.5).cos()).collect();
        let (mut a1, mut a2, mut b1, mut b2) = (y1.clone(), y2.clone(), y1.clone(), y2);
        backward_pair(&l, n, n, &mut a1, &mut a2);
        backward_pair_portable(&l, n, n, &mut b1, &mut b2);
        assert_eq!((bits(&a1), bits(&a2)), (bits(&b1), bits(&b2)));
        let mut c1 = y1;
        backward(&l, n, n, &mut c1);
        assert_eq!(
            bits(&c1),
            bits(&a1),
            "the pair gives each vector `backward`'s bits"
        );
    }

    /// Dense Cholesky of `Qt_FF` from scratch (textbook algorithm, independent of the updates).
    fn fresh_factor(data: &Data<'_>, support: &[usize]) -> Vec<f64> {
        let k = support.len();
        let mut l = vec![0.0; k * k];
        for i in 0..k {
            for j in 0..=i {
                let mut s = data.qt(support[i], support[j]);
                for c in 0..j {
                    s -= l[i * k + c] * l[j * k + c];
                }
                l[i * k + j] = if i == j { s.sqrt() } else { s / l[j * k + j] };
            }
        }
        l
    }

    fn assert_factor_matches(ws: &Workspace, data: &Data<'_>) {
        let k = ws.support.len();
        let fresh = fresh_factor(data, &ws.support);
        for i in 0..k {
            for j in 0..=i {
                let (a, b) = (ws.l[i * data.n + j], fresh[i * k + j]);
                assert!(
                    (a - b).abs() < 1e-12 * (1.0 + b.abs()),
                    "L[{i},{j}] {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn appends_and_downdates_match_a_fresh_factorisation() {
        let p = problem(12, 3, 0.1);
        let data = Data::new(&p);
        let mut ws = Workspace::default();
        ws.reset(p.len());
        ws.support.push(0);
        ws.in_support[0] = true;
        ws.l[0] = data.qt(0, 0).sqrt();
        for j in 1..10 {
            ws.enter(&data, j).unwrap();
            assert_factor_matches(&ws, &data);
        }
        for p_remove in [4, 0, 6, 2] {
            ws.remove(p_remove, data.n);
            assert_factor_matches(&ws, &data);
        }
        assert_eq!(ws.support, vec![1, 2, 5, 6, 7, 9]);
    }

    #[test]
    fn zero_pivot_swaps_an_exact_duplicate() {
        // Candidates 0 and 1 are identical but for the return; alpha = 0, so their Hessian
        // columns coincide and entering 1 beside 0 has a zero pivot: weight must move to 1.
        let s = Array2::from_shape_vec((3, 3), vec![1.0, 1.0, 0.2, 1.0, 1.0, 0.2, 0.2, 0.2, 1.0])
            .unwrap();
        let p =
            PortfolioProblem::new(vec![0.5, 0.6, 0.1], vec![0.3, 0.3, 0.4], s, 1.0, 0.0).unwrap();
        let data = Data::new(&p);
        let mut ws = Workspace::default();
        ws.reset(3);
        ws.support.push(0);
        ws.in_support[0] = true;
        ws.w[0] = 1.0;
        ws.l[0] = data.qt(0, 0).sqrt();
        ws.enter(&data, 1).unwrap();
        assert_eq!(ws.support, vec![1]);
        assert_eq!((ws.w[0], ws.w[2]), (0.0, 0.0));
        assert!((ws.w[1] - 1.0).abs() < 1e-15);
        assert_factor_matches(&ws, &data);
    }
}
