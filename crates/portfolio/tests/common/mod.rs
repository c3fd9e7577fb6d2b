//! Shared generators for the property tests: random beam-tree instances.
#![allow(dead_code)]

use portfolio::instances::BeamTree;
use portfolio::PortfolioProblem;
use proptest::prelude::*;

/// A random beam-tree shape with up to `max_n` candidates.
pub fn tree(max_n: usize) -> impl Strategy<Value = BeamTree> {
    (
        2..=max_n,
        1usize..=4,
        1usize..=4,
        0.0f64..=1.0,
        any::<bool>(),
        2u32..=100,
    )
        .prop_map(
            |(candidates, transitions, expand, copy_prob, with_replacement, vocab)| BeamTree {
                candidates,
                transitions,
                transition_len: 25,
                vocab,
                expand,
                copy_prob,
                with_replacement,
            },
        )
}

/// A random instance with `alpha` in `alphas` and `delta` in `[0, 3]`.
pub fn instance(
    max_n: usize,
    alphas: std::ops::RangeInclusive<f64>,
) -> impl Strategy<Value = PortfolioProblem> {
    (tree(max_n), any::<u64>(), 0.0f64..=3.0, alphas)
        .prop_map(|(t, seed, delta, alpha)| t.problem(seed, delta, alpha).unwrap())
}

/// The same problem with new `mu`, `delta`, `alpha`.
pub fn with(p: &PortfolioProblem, mu: Vec<f64>, delta: f64, alpha: f64) -> PortfolioProblem {
    PortfolioProblem::new(mu, p.u().to_vec(), p.similarity(), delta, alpha).unwrap()
}

/// Scale of a problem's reduced costs, for relative tolerances.
pub fn scale(p: &PortfolioProblem) -> f64 {
    let mu = p.mu();
    let spread = mu.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        - mu.iter().copied().fold(f64::INFINITY, f64::min);
    let qmax = (0..p.len())
        .map(|i| p.hessian_entry(i, i))
        .fold(0.0, f64::max);
    1.0 + spread + qmax
}

pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}
