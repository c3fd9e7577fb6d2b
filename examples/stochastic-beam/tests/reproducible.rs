//! A fixed seed gives a fixed plan: compared against a second plan with the same seed (same
//! tokens, same scores, same kept beams), and against plans with other seeds, whose Gumbel noise
//! (hence scores) differs.

mod common;

use common::{decoder, plan};

const PARAMS: &str = "horizon = 3\nbeam_width = 6\nn_expand = 4\ncdf_act = \"none\"";

/// The plan's tokens, each step's scores and each step's kept candidates.
type Trace = (Vec<tt_model::Token>, Vec<Vec<f64>>, Vec<Vec<usize>>);

fn trace(seed: u64) -> Trace {
    // A fresh decoder each time; `same_seed_same_plan` also reuses one.
    let mut d = decoder("stochastic_beam", PARAMS);
    let (_, tokens, diag) = plan(d.as_mut(), seed);
    let scores = diag.steps.iter().map(|s| s.scores.clone()).collect();
    let kept = diag.steps.iter().map(|s| s.kept.clone()).collect();
    (tokens, scores, kept)
}

#[test]
fn same_seed_same_plan() {
    for seed in [0, 1, 42] {
        assert_eq!(trace(seed), trace(seed), "seed {seed}");
    }
    // Per-plan state is reset: a decoder that planned before plans as a fresh one.
    let mut d = decoder("stochastic_beam", PARAMS);
    plan(d.as_mut(), 5);
    let (_, tokens, diag) = plan(d.as_mut(), 0);
    let (t0, s0, _) = trace(0);
    assert_eq!(tokens, t0);
    assert_eq!(diag.steps[0].scores, s0[0]);
}

#[test]
fn other_seeds_other_noise() {
    let (_, first, _) = trace(0);
    for seed in 1..5 {
        let (_, scores, _) = trace(seed);
        assert_ne!(scores[0], first[0], "seed {seed}");
    }
}
