//! Beam search against TT's `beam_plan` worked by hand on the closed-form test model (see
//! `common/mod.rs` for the rules).

mod common;

use common::*;
use decoders::{build_decoder, PlanRng};
use rand::SeedableRng;

const G: f64 = 0.99;

/// By hand: actions 0 and 1 are removed by the cdf filter, so each step chooses between 2 and
/// 3. At `s0 = 0`, `t = 0` scores `E[r] + g E[V]`: action 2 (reward bin 0, value bin 3) beats
/// action 3 (reward bin 3, value bin 0). The next observation is greedy: `(2 + 1) % 4 = 3`.
/// At `t = 1`, scores `E[r0] + g E[r1] + g^2 E[V1]`: action 3 (bins 3, 2) beats action 2
/// (bins 0, 0). Reward and value tokens are the greedy peaks.
#[test]
fn beam_search_returns_the_hand_computed_plan() {
    // The hand computation of the t = 0 and t = 1 choices, from the closed-form expectations.
    assert!(er(0, 2) + G * ev(0, 2) > er(0, 3) + G * ev(0, 3));
    assert!(
        er(0, 0) + G * ev(0, 0) > er(0, 2) + G * ev(0, 2),
        "action 0 would win unfiltered"
    );
    assert!(G * er(3, 3) + G * G * ev(3, 3) > G * er(3, 2) + G * G * ev(3, 2));
    let expected_tokens = vec![0, 2, 0, 3, 3, 3, 3, 2];
    let expected_value = er(0, 2) + G * er(3, 3) + G * G * ev(3, 3);

    for seed in 0..5 {
        let mut decoder =
            build_decoder("beam", table("horizon = 2\nbeam_width = 4\nn_expand = 8")).unwrap();
        let mut m = model();
        let mut rng = PlanRng::seed_from_u64(seed);
        let (plan, diag) = decoder.plan(&mut m, &heads(), &[0], &mut rng).unwrap();
        assert_eq!(plan.tokens, expected_tokens, "seed {seed}");
        assert!(
            (plan.value - expected_value).abs() < 1e-9,
            "{} vs {expected_value}",
            plan.value
        );
        assert_eq!(diag.steps.len(), 2);
        assert_eq!(diag.steps[0].scores.len(), 32);
        // Every candidate's score is one of the two hand-computed values.
        let t0 = [er(0, 2) + G * ev(0, 2), er(0, 3) + G * ev(0, 3)];
        assert!(diag.steps[0]
            .scores
            .iter()
            .all(|s| t0.iter().any(|x| (s - x).abs() < 1e-9)));
        // TT's loop: one reorder per expansion and prune, one step per sampled token except
        // the last value token (nothing is decoded after it).
        let calls = m.calls();
        assert_eq!(calls.begin, 1);
        assert_eq!(calls.step, 4 + 2);
        assert_eq!(calls.reorder, 3);
    }
}

/// Same plan from a prefix with context transitions longer than the window (the crop must not
/// disturb planning), and TT's default horizon/beam with the test model.
#[test]
fn plans_from_a_cropped_context() {
    // Five context transitions (s, a, r, v) then s0 = 0; window = 2 transitions.
    let mut prefix: Vec<u32> = [1, 2, 3, 3].repeat(5);
    prefix.push(0);
    let mut decoder = build_decoder(
        "beam",
        table("horizon = 2\nbeam_width = 4\nn_expand = 8\nmax_context_transitions = 2"),
    )
    .unwrap();
    let mut rng = PlanRng::seed_from_u64(1);
    let (plan, _) = decoder
        .plan(&mut model(), &heads(), &prefix, &mut rng)
        .unwrap();
    assert_eq!(plan.tokens, vec![0, 2, 0, 3, 3, 3, 3, 2]);
}

/// Disabling the cdf filter lets action 0 (the unfiltered best at s0) be chosen: the filter,
/// not the scoring, is what excluded it above.
#[test]
fn without_the_cdf_filter_the_unfiltered_best_wins() {
    let mut decoder = build_decoder(
        "beam",
        table("horizon = 1\nbeam_width = 4\nn_expand = 64\ncdf_act = \"none\""),
    )
    .unwrap();
    let mut rng = PlanRng::seed_from_u64(3);
    let (plan, _) = decoder
        .plan(&mut model(), &heads(), &[0], &mut rng)
        .unwrap();
    // Action 0 and 1 tie (same bins); the first sampled of them wins.
    assert!(
        plan.tokens[1] == 0 || plan.tokens[1] == 1,
        "{:?}",
        plan.tokens
    );
    assert!((plan.value - (er(0, 0) + G * ev(0, 0))).abs() < 1e-9);
}
