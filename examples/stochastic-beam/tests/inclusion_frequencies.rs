//! One step of stochastic beam search over all children is Gumbel-top-k sampling without
//! replacement. Compared against the closed form of drawing 2 of 4 actions without replacement
//! with probabilities proportional to `p = (0.1, 0.2, 0.32, 0.38)`:
//! `P(i in S) = p_i + sum_{j != i} p_j p_i / (1 - p_j)`.
//!
//! Setting: horizon 1, K = M = 1, V = 4, `cdf_act = "none"`, beam width 2, `n_expand = 100`
//! (200 sampled children of the root per plan; the chance that an action is missing from them is
//! below `4 * 0.9^200 < 3e-9` per plan, so the expansion covers all four children). The greedy
//! reward and value tokens add the same log-probability to every action (checked below on the
//! model's own rules), so the perturbed log-probabilities rank like `ln p_a + Gumbel`.
//!
//! Tolerance: per action, a binomial z-bound `|n_i - N pi_i| <= 4 sqrt(N pi_i (1 - pi_i))` over
//! `N = 20 000` plans: two-sided false-alarm rate 6.3e-5 per action, at most 2.6e-4 for the
//! four (normal approximation, `N pi_i (1 - pi_i) > 3500`). The same bound rejects sampling with
//! replacement (`pi_i = 1 - (1 - p_i)^2`, off by more than 20 standard deviations on action 1)
//! and plain top-k (always actions 2 and 3), both checked here.

mod common;

use common::{decoder, log_softmax, plan, rule, ACTION_P};
use decoders::PlanRng;
use rand::{RngExt, SeedableRng};
use tt_model::SequenceModel;

const PLANS: usize = 20_000;
const Z_BOUND: f64 = 4.0;
const PARAMS: &str =
    "horizon = 1\nbeam_width = 2\nn_expand = 100\ncdf_act = \"none\"\nk_act = \"none\"";

/// `P(i in S)` for two draws without replacement, proportional to `p`.
fn without_replacement(p: &[f64; 4]) -> [f64; 4] {
    std::array::from_fn(|i| {
        p[i] + (0..4)
            .filter(|j| *j != i)
            .map(|j| p[j] * p[i] / (1.0 - p[j]))
            .sum::<f64>()
    })
}

/// `P(i in S)` for two draws with replacement.
fn with_replacement(p: &[f64; 4]) -> [f64; 4] {
    std::array::from_fn(|i| 1.0 - (1.0 - p[i]).powi(2))
}

/// `Err` naming the action whose count is outside the z-bound around `trials * pi`.
fn z_ok(counts: &[usize; 4], trials: usize, pi: &[f64; 4]) -> Result<(), String> {
    for (i, (c, q)) in counts.iter().zip(pi).enumerate() {
        let expected = trials as f64 * q;
        let sd = (trials as f64 * q * (1.0 - q)).sqrt();
        let off = (*c as f64 - expected).abs();
        if (sd == 0.0 && off > 0.0) || off > Z_BOUND * sd {
            return Err(format!(
                "action {i}: {c} inclusions, expected {expected:.1} +- {sd:.1} (counts {counts:?})"
            ));
        }
    }
    Ok(())
}

/// How often each action is among the two kept beams over `PLANS` seeds.
fn decoder_counts() -> [usize; 4] {
    let mut d = decoder("stochastic_beam", PARAMS);
    let mut counts = [0usize; 4];
    for seed in 0..PLANS as u64 {
        let (model, _, diag) = plan(d.as_mut(), seed);
        let kept = &diag.steps[0].kept;
        assert_eq!(kept.len(), 2, "seed {seed}");
        for c in kept {
            counts[model.history(*c)[1] as usize] += 1;
        }
    }
    counts
}

#[test]
fn greedy_reward_and_value_tokens_add_the_same_log_probability() {
    let f = rule();
    let mut out = [0f32; 5];
    let mut greedy = Vec::new();
    for a in 0..4u32 {
        f(&[0, a], 2, &mut out);
        let r = (0..4).max_by(|x, y| out[*x].total_cmp(&out[*y])).unwrap();
        let lr = log_softmax(&out, r);
        f(&[0, a, r as u32], 3, &mut out);
        let v = (0..4).max_by(|x, y| out[*x].total_cmp(&out[*y])).unwrap();
        greedy.push(lr + log_softmax(&out, v));
    }
    assert!(
        greedy.iter().all(|g| (g - greedy[0]).abs() < 1e-12),
        "{greedy:?}"
    );
}

#[test]
fn inclusion_frequencies_match_sampling_without_replacement() {
    let counts = decoder_counts();
    assert_eq!(counts.iter().sum::<usize>(), 2 * PLANS);
    z_ok(&counts, PLANS, &without_replacement(&ACTION_P)).unwrap();
    // The same counts are far from the alternatives.
    assert!(z_ok(&counts, PLANS, &with_replacement(&ACTION_P)).is_err());
    assert!(z_ok(&counts, PLANS, &[0.0, 0.0, 1.0, 1.0]).is_err());
}

/// The bound has power: counts drawn with replacement, and plain top-k, are rejected against
/// the without-replacement closed form, and accepted against their own.
#[test]
fn the_bound_rejects_sampling_with_replacement_and_top_k() {
    let mut rng = PlanRng::seed_from_u64(7);
    let mut draw = || {
        let u: f64 = rng.random();
        let mut acc = 0.0;
        ACTION_P
            .iter()
            .position(|p| {
                acc += p;
                u < acc
            })
            .unwrap_or(3)
    };
    let mut counts = [0usize; 4];
    for _ in 0..PLANS {
        let (a, b) = (draw(), draw());
        counts[a] += 1;
        if b != a {
            counts[b] += 1;
        }
    }
    z_ok(&counts, PLANS, &with_replacement(&ACTION_P)).unwrap();
    assert!(z_ok(&counts, PLANS, &without_replacement(&ACTION_P)).is_err());
    let top_k = [0, 0, PLANS, PLANS];
    z_ok(&top_k, PLANS, &[0.0, 0.0, 1.0, 1.0]).unwrap();
    assert!(z_ok(&top_k, PLANS, &without_replacement(&ACTION_P)).is_err());
}

#[test]
fn the_closed_form_includes_two_actions() {
    let pi = without_replacement(&ACTION_P);
    assert!((pi.iter().sum::<f64>() - 2.0).abs() < 1e-12, "{pi:?}");
}
