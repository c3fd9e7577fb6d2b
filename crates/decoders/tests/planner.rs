//! The closed loop (context, prefix, plan, first action) on the closed-form test model, against
//! expectations derived by hand from the rules of TT's `plan.py` (`update_context`,
//! discretisation, the context crop). The expected tokens are worked out on paper, not taken from
//! running TT's code.

mod common;

use common::*;
use decoders::{build_decoder, DecodeError, PlanRng, Planner, PlannerConfig};
use rand::SeedableRng;
use tt_model::Discretizer;

/// Edges per dimension `[obs, act, r, R]` (V = 4); bin centres of r and R match `common`.
fn discretizer() -> Discretizer {
    Discretizer::new(vec![
        vec![0.0, 1.0, 2.0, 3.0, 4.0],
        vec![-2.0, -1.0, 0.0, 1.0, 2.0],
        vec![0.0, 1.0, 2.0, 3.0, 4.0],
        vec![0.0, 10.0, 20.0, 30.0, 40.0],
    ])
    .unwrap()
}

/// Every expected token below was derived by hand from TT's `plan.py` rules applied to the
/// `discretizer` edges: observations, actions and rewards are binned by the edges (values
/// outside the range clip to the end bins), the context transition's value is TT's
/// placeholder (`1e6`, so the top value bin), and only the last `max_context_transitions`
/// transitions stay in the context. The first action follows from the closed-form model in
/// `common`: TT's cdf filter leaves actions 2 and 3 at `s0`, whose step-0 returns are 30.0 and
/// 13.6, so the 4 beams kept from the 32 first candidates all took action 2 unless fewer than
/// 4 of the 32 draws were action 2 (probability 1.1e-5 at `p = 0.32 / 0.7`). This is a hand
/// derivation of TT's rules, not a comparison with TT's code.
#[test]
fn closed_loop_context_matches_hand_derived_tt_plan_rules() {
    let decoder = build_decoder(
        "beam",
        table("horizon = 2\nbeam_width = 4\nn_expand = 8\nmax_context_transitions = 2"),
    )
    .unwrap();
    let mut m = model();
    let mut p = Planner::new(decoder, &mut m, discretizer(), PlannerConfig::default()).unwrap();
    let mut rng = PlanRng::seed_from_u64(0);
    // obs 0.5 -> token 0; the first action is token 2 (see above) -> midpoint 0.5.
    let (a, diag) = p.act(&[0.5], &mut rng).unwrap();
    assert_eq!(a, vec![0.5]);
    assert_eq!(p.last_prefix(), &[0]);
    assert_eq!(diag.steps.len(), 2);
    // Context transition: obs 0.5 -> 0, action 0.5 -> 2, reward 3.7 -> 3, placeholder 1e6 ->
    // top bin 3 (TT's update_context).
    p.observe(&[0.5], &a, 3.7).unwrap();
    let _ = p.act(&[3.2], &mut rng).unwrap();
    assert_eq!(p.last_prefix(), &[0, 2, 3, 3, 3]);
    // Only the last `max_context_transitions` (2) transitions are kept.
    p.observe(&[1.5], &[-1.5], 0.2).unwrap();
    p.observe(&[2.5], &[1.9], -5.0).unwrap();
    assert_eq!(p.context_len(), 2);
    let (a, _) = p.act(&[0.0], &mut rng).unwrap();
    assert_eq!(p.last_prefix(), &[1, 0, 0, 3, 2, 3, 0, 3, 0]);
    assert_eq!(a.len(), 1);
    p.reset();
    assert_eq!(p.context_len(), 0);
}

#[test]
fn bad_inputs_are_typed_errors() {
    let decoder = build_decoder("beam", table("horizon = 1\nbeam_width = 2")).unwrap();
    let mut m = model();
    let mut p = Planner::new(decoder, &mut m, discretizer(), PlannerConfig::default()).unwrap();
    let mut rng = PlanRng::seed_from_u64(0);
    assert!(matches!(
        p.act(&[0.5, 1.0], &mut rng),
        Err(DecodeError::InvalidInput(_))
    ));
    assert!(matches!(
        p.act(&[f64::NAN], &mut rng),
        Err(DecodeError::InvalidInput(_))
    ));
    assert!(matches!(
        p.observe(&[0.5], &[], 1.0),
        Err(DecodeError::InvalidInput(_))
    ));
    let wrong = Discretizer::new(vec![vec![0.0, 1.0, 2.0]; 4]).unwrap();
    let decoder = build_decoder("beam", toml::Table::new()).unwrap();
    assert!(Planner::new(decoder, &mut m, wrong, PlannerConfig::default()).is_err());
}
