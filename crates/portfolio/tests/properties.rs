//! Property tests of the solutions over random beam-tree instances. Each property is a fact
//! about the optimum of the convex problem, checked against the problem's own KKT conditions,
//! against the other (independent) backends, or against closed forms.

#![allow(clippy::needless_range_loop)] // index loops mirror the formulas

mod common;

use common::{instance, max_abs_diff, scale, with};
use portfolio::{
    BackendKind, ClarabelBackend, NativeBackend, OsqpBackend, PortfolioProblem, QpBackend,
};
use proptest::prelude::*;

fn native(p: &PortfolioProblem) -> Vec<f64> {
    NativeBackend::default().solve(p).unwrap().weights
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    /// Every backend returns a point of the simplex with a small KKT residual; the native
    /// solver's certificate is exact up to rounding.
    #[test]
    fn feasible_and_kkt_certified(p in instance(64, 0.0..=1.0)) {
        for kind in BackendKind::ALL {
            let sol = kind.build().solve(&p).unwrap();
            prop_assert!(sol.weights.iter().all(|&w| w >= 0.0), "{kind}");
            prop_assert!((sol.weights.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{kind}");
            let tol = match kind { BackendKind::Native => 1e-11, _ => 1e-4 };
            prop_assert!(sol.kkt_residual <= tol * scale(&p), "{kind}: kkt {}", sol.kkt_residual);
        }
    }

    /// The three backends agree on the optimal value, and on the weights (the optimum is
    /// unique because alpha > 0 makes the problem strongly convex).
    #[test]
    fn backends_agree(p in instance(64, 0.01..=1.0)) {
        let reference = NativeBackend::default().solve(&p).unwrap();
        let others: [Box<dyn QpBackend>; 2] = [Box::new(ClarabelBackend::default()), Box::new(OsqpBackend::default())];
        for b in others {
            let sol = b.solve(&p).unwrap();
            prop_assert!((sol.objective - reference.objective).abs() < 1e-6 * (1.0 + reference.objective.abs()),
                "{}: {} vs native {}", b.name(), sol.objective, reference.objective);
            // Strong convexity: |w - w*|^2 <= (f(w) - f*) / alpha; allow solver tolerance.
            prop_assert!(max_abs_diff(&sol.weights, &reference.weights) < 1e-3,
                "{}: {:?} vs {:?}", b.name(), sol.weights, reference.weights);
            // The native answer is never worse than a tolerance-based one.
            prop_assert!(reference.objective <= sol.objective + 1e-12 * scale(&p));
        }
    }

    /// Relabelling the candidates relabels the weights.
    #[test]
    fn permutation_equivariant(p in instance(64, 0.01..=1.0), seed in any::<u64>()) {
        let n = p.len();
        let mut perm: Vec<usize> = (0..n).collect();
        // Fisher-Yates with a tiny LCG, so the permutation is reproducible from `seed`.
        let mut state = seed | 1;
        for i in (1..n).rev() {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            perm.swap(i, (state >> 33) as usize % (i + 1));
        }
        let s = p.similarity();
        let q = PortfolioProblem::new(
            perm.iter().map(|&i| p.mu()[i]).collect(),
            perm.iter().map(|&i| p.u()[i]).collect(),
            ndarray::Array2::from_shape_fn((n, n), |(a, b)| s[[perm[a], perm[b]]]),
            p.delta(), p.alpha()).unwrap();
        let w = native(&p);
        let wq = native(&q);
        let permuted: Vec<f64> = perm.iter().map(|&i| w[i]).collect();
        prop_assert!(max_abs_diff(&permuted, &wq) < 1e-10);
    }

    /// Adding a constant to every return changes nothing (the budget constraint absorbs it).
    #[test]
    fn invariant_to_shifting_mu(p in instance(64, 0.01..=1.0), c in -100.0f64..100.0) {
        let shifted: Vec<f64> = p.mu().iter().map(|m| m + c).collect();
        let q = with(&p, shifted, p.delta(), p.alpha());
        prop_assert!(max_abs_diff(&native(&p), &native(&q)) < 1e-9);
    }

    /// Scaling mu, delta and alpha together scales the objective, not the argmin.
    #[test]
    fn invariant_to_joint_scaling(p in instance(64, 0.01..=1.0), c in 0.01f64..100.0) {
        let scaled: Vec<f64> = p.mu().iter().map(|m| m * c).collect();
        let q = with(&p, scaled, p.delta() * c, p.alpha() * c);
        prop_assert!(max_abs_diff(&native(&p), &native(&q)) < 1e-9);
    }

    /// A dominant alpha makes the weights uniform: the optimum is within
    /// `max|grad of the rest| / (2 alpha)` of 1/N.
    #[test]
    fn large_alpha_gives_uniform_weights(p in instance(64, 0.01..=1.0)) {
        let q = with(&p, p.mu().to_vec(), p.delta(), 1e6);
        let n = p.len() as f64;
        prop_assert!(native(&q).iter().all(|w| (w - 1.0 / n).abs() < 1e-5));
    }

    /// Without risk and with a negligible alpha, all mass goes to the best return (when it is
    /// best by more than 2 alpha, the exact optimum is that vertex).
    #[test]
    fn no_risk_puts_mass_on_argmax(p in instance(64, 0.01..=1.0)) {
        let q = with(&p, p.mu().to_vec(), 0.0, 1e-9);
        let mut order: Vec<usize> = (0..p.len()).collect();
        order.sort_by(|&a, &b| p.mu()[b].total_cmp(&p.mu()[a]));
        prop_assume!(p.mu()[order[0]] - p.mu()[order[1]] > 1e-6);
        let w = native(&q);
        prop_assert!((w[order[0]] - 1.0).abs() < 1e-12, "{:?}", w);
    }

    /// With delta = 0 the problem is the Euclidean projection of mu / (2 alpha) onto the
    /// simplex, which has a sort-based closed form (Held et al. / Duchi et al. 2008).
    #[test]
    fn zero_delta_is_a_simplex_projection(p in instance(64, 0.001..=1.0)) {
        let q = with(&p, p.mu().to_vec(), 0.0, p.alpha());
        let y: Vec<f64> = p.mu().iter().map(|m| m / (2.0 * p.alpha())).collect();
        let mut sorted = y.clone();
        sorted.sort_by(|a, b| b.total_cmp(a));
        let mut cum = 0.0;
        let mut tau = 0.0;
        for (k, v) in sorted.iter().enumerate() {
            cum += v;
            let t = (cum - 1.0) / (k as f64 + 1.0);
            if v - t > 0.0 { tau = t; }
        }
        let exact: Vec<f64> = y.iter().map(|v| (v - tau).max(0.0)).collect();
        prop_assert!(max_abs_diff(&native(&q), &exact) < 1e-9);
    }

    /// Raising one candidate's return never lowers its weight.
    #[test]
    fn monotone_in_own_return(p in instance(64, 0.01..=1.0), pick in any::<prop::sample::Index>(), bump in 1e-6f64..1.0) {
        let i = pick.index(p.len());
        let mut mu = p.mu().to_vec();
        mu[i] += bump;
        let q = with(&p, mu, p.delta(), p.alpha());
        prop_assert!(native(&q)[i] >= native(&p)[i] - 1e-10);
    }

    /// alpha = 0 with duplicate candidates (sampling beams with replacement) makes Sigma
    /// singular and the optimum possibly non-unique: the native solver must still certify an
    /// optimum, with the same value as Clarabel.
    #[test]
    fn singular_covariance_is_handled(t in common::tree(32), seed in any::<u64>(), delta in 0.1f64..=3.0) {
        let t = portfolio::instances::BeamTree { with_replacement: true, copy_prob: 1.0, ..t };
        let p = t.problem(seed, delta, 0.0).unwrap();
        let sol = NativeBackend::default().solve(&p).unwrap();
        prop_assert!(sol.kkt_residual < 1e-9 * scale(&p), "kkt {}", sol.kkt_residual);
        let reference = ClarabelBackend::default().solve(&p).unwrap();
        prop_assert!(sol.objective <= reference.objective + 1e-7);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    /// Exact duplicates of the heaviest candidate (same std and similarity row, returns raised
    /// by `bumps`) with alpha = 0: Q is singular and the duplicates' split is non-unique. They
    /// are interchangeable in the covariance, so the optimal value equals that of the original
    /// problem with that candidate's return raised to the best duplicate's: an independent
    /// check of the value.
    #[test]
    fn exact_duplicates_with_zero_alpha(p in instance(24, 0.0..=0.0), bumps in prop::collection::vec(0.0f64..0.1, 1..5)) {
        prop_assume!(p.delta() > 0.05);
        let base = native(&p);
        let k = (0..p.len()).max_by(|&a, &b| base[a].total_cmp(&base[b])).unwrap();
        let n = p.len();
        let m = n + bumps.len();
        let src = |i: usize| if i < n { i } else { k };
        let mut mu = p.mu().to_vec();
        mu.extend(bumps.iter().map(|b| p.mu()[k] + b));
        let u: Vec<f64> = (0..m).map(|i| p.u()[src(i)]).collect();
        let s = p.similarity();
        let sd = ndarray::Array2::from_shape_fn((m, m), |(i, j)| if src(i) == src(j) { 1.0 } else { s[[src(i), src(j)]] });
        let dup = PortfolioProblem::new(mu, u, sd, p.delta(), 0.0).unwrap();
        let sol = NativeBackend::default().solve(&dup).unwrap();
        prop_assert!(sol.kkt_residual < 1e-10 * scale(&dup), "kkt {}", sol.kkt_residual);
        let mut mu_best = p.mu().to_vec();
        mu_best[k] += bumps.iter().copied().fold(0.0, f64::max);
        let best = NativeBackend::default().solve(&with(&p, mu_best, p.delta(), 0.0)).unwrap();
        prop_assert!((sol.objective - best.objective).abs() < 1e-12 * scale(&p), "{} vs {}", sol.objective, best.objective);
    }
}

/// At a decoding-sized instance (N = 128, paper defaults) all three backends reach the same
/// optimum; the native one certifies it to rounding.
#[test]
fn backends_agree_at_decoding_size() {
    let p = portfolio::instances::BeamTree {
        candidates: 128,
        ..Default::default()
    }
    .problem(11, 1.0, 0.1)
    .unwrap();
    let sols: Vec<_> = BackendKind::ALL
        .iter()
        .map(|k| k.build().solve(&p).unwrap())
        .collect();
    assert!(sols[0].kkt_residual < 1e-13, "{}", sols[0].kkt_residual);
    for s in &sols[1..] {
        assert!((s.objective - sols[0].objective).abs() < 1e-7);
        assert!(max_abs_diff(&s.weights, &sols[0].weights) < 1e-4);
    }
}
