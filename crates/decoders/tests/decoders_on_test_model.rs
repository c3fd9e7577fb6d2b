//! Every decoder on the closed-form test model (`common/mod.rs`): equivalences, the PBS limits
//! derived from its QP's optimality conditions, reproducibility, error propagation.

mod common;

use common::*;
use decoders::pbs::{FailurePolicy, PbsParams};
use decoders::{build_decoder, DecodeError, Decoder, Pbs, PlanRng, Recovery};
use rand::SeedableRng;
use std::sync::Arc;
use tt_model::testing::ClosedFormModel;
use tt_model::SequenceModel;

fn plan(name: &str, params: &str, seed: u64) -> (decoders::Plan, decoders::PlanDiagnostics) {
    let mut d = build_decoder(name, table(params)).unwrap();
    let mut rng = PlanRng::seed_from_u64(seed);
    d.plan(&mut model(), &heads(), &[0], &mut rng).unwrap()
}

/// Diverse beam search with one group has no penalty and one top-b prune: it must equal beam
/// search draw for draw (same seed, same RNG consumption).
#[test]
fn diverse_beam_with_one_group_is_beam_search() {
    let p = "horizon = 3\nbeam_width = 4\nn_expand = 3\ncdf_act = \"none\"";
    for seed in 0..4 {
        let (bp, bd) = plan("beam", p, seed);
        let (dp, dd) = plan(
            "diverse_beam",
            &format!("{p}\ngroups = 1\ndiversity = 0.7"),
            seed,
        );
        assert_eq!(bp, dp);
        for (b, d) in bd.steps.iter().zip(&dd.steps) {
            assert_eq!(b.scores, d.scores);
            assert_eq!(b.kept, d.kept);
        }
    }
}

/// With two groups and a huge penalty, the second group must avoid the first group's action
/// (the closed form says action 2 is best at s0; group 1 is pushed to action 3).
#[test]
fn diverse_beam_groups_avoid_each_others_actions() {
    let (_, d) = plan(
        "diverse_beam",
        "horizon = 1\nbeam_width = 2\nn_expand = 16\ngroups = 2\ndiversity = 100",
        5,
    );
    let kept = &d.steps[0].kept;
    assert_eq!(kept.len(), 2);
    let t0_best = er(0, 2) + 0.99 * ev(0, 2);
    assert!((d.steps[0].returns[kept[0]] - t0_best).abs() < 1e-9);
    let t0_other = er(0, 3) + 0.99 * ev(0, 3);
    assert!((d.steps[0].returns[kept[1]] - t0_other).abs() < 1e-9);
}

/// Every registered decoder gives the same plan and diagnostics for the same seed, and a plan
/// that depends on the seed.
///
/// All four registered decoders are stochastic: each draws its action tokens from the model's
/// softmax through the [`PlanRng`] (TT's beam search samples `n_expand` children per beam, it is
/// not a deterministic top-k search; PBS also samples its prune). A decoder added later that
/// is deterministic would fail the seed checks and needs an exemption here.
///
/// Why the seed checks cannot flake (the seeds are fixed, so each check always passes or always
/// fails; the probabilities below are those of a correct decoder failing at seeds picked blind):
/// - With `beam_width = 1`, `n_expand = 1` (`samples = 1`) each decoder keeps its only
///   candidate, so the plan is one ancestral sample: three actions drawn from `(0.1, 0.2, 0.32,
///   0.38)` (no cdf filter), with the observation, reward and value tokens greedy functions of
///   them. Eight seeds give eight identical plans with probability
///   `(sum_a p_a^8)^3 = 1.6e-10`. With wider beams the decoders converge on the best plan, so
///   equal plans across seeds would be correct, which is why the plan check uses one beam.
/// - At the wider settings, the candidates scored at step 0 are 12 (16 for sampling)
///   independent action draws whose return tells `{0, 1}`, 2 and 3 apart (`common`: actions 0
///   and 1 have the same reward and value bins at `s0`). Two seeds give the same step-0
///   returns with probability `(0.3^2 + 0.32^2 + 0.38^2)^12 = 2.1e-6`.
#[test]
fn every_decoder_is_reproducible_for_a_fixed_seed() {
    for name in decoders::Registry::with_builtins().decoder_kinds() {
        let params = if name == "sampling" {
            "horizon = 3\nsamples = 16"
        } else {
            "horizon = 3\nbeam_width = 4\nn_expand = 3\ncdf_act = \"none\""
        };
        let (p1, d1) = plan(name, params, 42);
        let (p2, d2) = plan(name, params, 42);
        assert_eq!(p1, p2, "{name}");
        for (a, b) in d1.steps.iter().zip(&d2.steps) {
            assert_eq!(a.scores, b.scores, "{name}");
            assert_eq!(a.kept, b.kept, "{name}");
        }

        let (_, d3) = plan(name, params, 43);
        assert_ne!(
            d1.steps[0].returns, d3.steps[0].returns,
            "{name}: seeds 42 and 43 scored the same step-0 candidates"
        );

        let one = if name == "sampling" {
            "horizon = 3\nsamples = 1"
        } else {
            "horizon = 3\nbeam_width = 1\nn_expand = 1\ncdf_act = \"none\""
        };
        let plans: Vec<decoders::Plan> = (0..8).map(|seed| plan(name, one, seed).0).collect();
        assert!(
            plans.iter().any(|p| *p != plans[0]),
            "{name}: seeds 0..8 all gave the plan {:?}",
            plans[0]
        );
    }
}

/// PBS with delta = 0 solves `min alpha w'w - mu'w` on the simplex: its KKT conditions give
/// `w_i = max(0, mu_i - lambda) / (2 alpha)`, so for alpha far below the gap between the best
/// and the second-best mean, all weight sits on the best candidates (copies of one sequence)
/// and every sample picks them: effective beam width 1.
#[test]
fn pbs_with_no_risk_and_tiny_alpha_concentrates_on_the_best() {
    let (p, d) = plan(
        "pbs",
        "horizon = 1\nbeam_width = 8\nn_expand = 4\ndelta = 0.0\nalpha = 1e-6",
        9,
    );
    let step = &d.steps[0];
    // PBS's scores are the portfolio weights, its candidates' returns the means `mu`.
    let (weights, mu) = (&step.scores, &step.returns);
    let best = er(0, 2) + 0.99 * ev(0, 2);
    let on_best: f64 = weights
        .iter()
        .zip(mu)
        .filter(|(_, m)| (*m - best).abs() < 1e-9)
        .map(|(w, _)| w)
        .sum();
    assert!(on_best > 1.0 - 1e-9, "weight on the best: {on_best}");
    assert_eq!(step.effective_beam_width, 1);
    assert_eq!(p.tokens[1], 2);
    assert_eq!(step.solve.as_ref().expect("solved").backend, "native");
}

/// With alpha dominating (`alpha w'w` with delta = 0), the KKT solution is
/// `w_i = 1/N + (mu_i - mean mu) / (2 alpha)`: uniform within `max|mu - mean| / (2 alpha)`.
/// Sampling with replacement then keeps actions in proportion to their share of the
/// candidates (binomial, 5 standard deviations), not only the best one.
#[test]
fn pbs_with_large_alpha_samples_near_uniformly() {
    let alpha = 1e4;
    let (_, d) = plan(
        "pbs",
        &format!("horizon = 1\nbeam_width = 400\nn_expand = 1\ndelta = 0.0\nalpha = {alpha}"),
        11,
    );
    let step = &d.steps[0];
    let (weights, mu) = (&step.scores, &step.returns);
    assert!(step.solve.is_some());
    let n = weights.len() as f64;
    let mean: f64 = mu.iter().sum::<f64>() / n;
    let spread = mu.iter().map(|m| (m - mean).abs()).fold(0.0, f64::max);
    let bound = spread / (2.0 * alpha) + 1e-9;
    for w in weights {
        assert!(
            (w - 1.0 / n).abs() <= bound,
            "w = {w}, 1/N = {}, bound {bound}",
            1.0 / n
        );
    }
    let best = er(0, 2) + 0.99 * ev(0, 2);
    let share = mu.iter().filter(|m| (*m - best).abs() < 1e-9).count() as f64 / n;
    let kept_best = step
        .kept
        .iter()
        .filter(|c| (step.returns[**c] - best).abs() < 1e-9)
        .count() as f64;
    let b = step.kept.len() as f64;
    let sd = (b * share * (1.0 - share)).sqrt();
    assert!(
        (kept_best - b * share).abs() < 5.0 * sd,
        "kept {kept_best} of {b}, share {share}"
    );
    assert!(step.effective_beam_width == 2);
    assert!(step.distinct_candidates > 200);
}

/// A backend that always fails (a test double for a broken solver).
struct Broken;

impl portfolio::QpBackend for Broken {
    fn name(&self) -> &'static str {
        "broken"
    }
    fn solve(
        &self,
        _: &portfolio::PortfolioProblem,
    ) -> Result<portfolio::Portfolio, portfolio::SolveError> {
        Err(portfolio::SolveError::Setup {
            backend: "broken",
            reason: "always fails".into(),
        })
    }
}

fn pbs_with(backends: Vec<Box<dyn portfolio::QpBackend>>, on_failure: FailurePolicy) -> Pbs {
    let search = decoders::config::TtSearchParams {
        horizon: 2,
        beam_width: 4,
        n_expand: 2,
        ..Default::default()
    };
    let params = PbsParams {
        on_failure,
        ..Default::default()
    };
    Pbs::with_backends(&search, &params, backends).unwrap()
}

/// Solver failures are never silent: a retry is recorded and the next backend's weights are
/// used; when every backend fails, top-b is used for the step and recorded; with the `error`
/// policy planning stops with an error naming the step and backend.
#[test]
fn pbs_solver_failures_follow_the_policy_and_are_recorded() {
    let mut rng = PlanRng::seed_from_u64(0);
    let mut retry = pbs_with(
        vec![Box::new(Broken), portfolio::BackendKind::Native.build()],
        FailurePolicy::TopB,
    );
    let (_, d) = retry.plan(&mut model(), &heads(), &[0], &mut rng).unwrap();
    for s in &d.steps {
        assert_eq!(s.solver_events.len(), 1);
        assert_eq!(
            s.solver_events[0].recovery,
            Recovery::Retry {
                backend: "native".into()
            }
        );
        assert_eq!(s.solve.as_ref().unwrap().backend, "native");
    }

    let mut top_b = pbs_with(vec![Box::new(Broken)], FailurePolicy::TopB);
    let (_, d) = top_b.plan(&mut model(), &heads(), &[0], &mut rng).unwrap();
    assert_eq!(d.solver_events().count(), 2);
    let top_b_rule = Recovery::Fallback {
        rule: "top_b".into(),
    };
    assert!(d.solver_events().all(|e| e.recovery == top_b_rule));
    assert!(d.steps.iter().all(|s| s.solve.is_none()));
    // Top-b of the step: the kept candidates are the best by return.
    let s0 = &d.steps[0];
    assert_eq!(s0.kept, decoders::decoder::top_k_indices(&s0.returns, 4));

    let mut strict = pbs_with(vec![Box::new(Broken)], FailurePolicy::Error);
    let err = strict
        .plan(&mut model(), &heads(), &[0], &mut rng)
        .unwrap_err();
    assert!(
        matches!(err, DecodeError::Portfolio { step: 0, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("broken"), "{err}");
}

/// NaN logits from the model surface as a typed error naming the planning step.
#[test]
fn non_finite_logits_are_an_error_naming_the_step() {
    let base = rule();
    let nan_at_second_value: tt_model::testing::LogitFn = Arc::new(move |w, dim, out| {
        base(w, dim, out);
        if dim == 3 && w.len() > 4 {
            out[0] = f32::NAN;
        }
    });
    let mut m = ClosedFormModel::new(layout(), nan_at_second_value);
    let mut d = build_decoder("beam", table("horizon = 3\nbeam_width = 2\nn_expand = 2")).unwrap();
    let err = d
        .plan(&mut m, &heads(), &[0], &mut PlanRng::seed_from_u64(0))
        .unwrap_err();
    match err {
        DecodeError::Model {
            step,
            phase,
            source,
        } => {
            assert_eq!((step, phase), (1, "reward"));
            assert!(matches!(
                source,
                tt_model::ModelError::NonFiniteLogits { .. }
            ));
        }
        other => panic!("unexpected {other}"),
    }
    // A prefix that is not whole transitions plus one observation.
    let err = d
        .plan(
            &mut model(),
            &heads(),
            &[0, 1],
            &mut PlanRng::seed_from_u64(0),
        )
        .unwrap_err();
    assert!(matches!(err, DecodeError::InvalidPrefix(_)));
}

/// The sampling decoder keeps every trajectory and plans with the best return among them, and
/// its draws cover the action distribution: without filters the support of the test model's
/// action softmax is all four actions (`common`: probabilities 0.1, 0.2, 0.32, 0.38; the stop
/// token is never sampled), so each appears among the first actions of 256 samples. A given
/// action is missed with probability `(1 - p)^256`; summed over the four actions that is
/// `0.9^256 + 0.8^256 + 0.68^256 + 0.62^256 = 1.9e-12`.
#[test]
fn sampling_keeps_all_and_returns_the_best() {
    let mut m = model();
    let mut d = build_decoder("sampling", table("horizon = 2\nsamples = 256")).unwrap();
    let (p, d) = d
        .plan(&mut m, &heads(), &[0], &mut PlanRng::seed_from_u64(3))
        .unwrap();
    assert!(d.steps.iter().all(|s| s.kept.len() == 256));
    let last = d.steps.last().unwrap();
    let best = last
        .returns
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(p.value, best);
    // The model holds every kept trajectory; token 1 is its first action (prefix `[0]`).
    assert_eq!(m.rows(), 256);
    let first_actions: std::collections::BTreeSet<u32> =
        (0..m.rows()).map(|row| m.history(row)[1]).collect();
    assert_eq!(first_actions, (0..4).collect());
}

/// Calibration: PBS divides the reward/value logits by the heads' temperatures for its moments
/// (flatter softmax, means pulled towards the bin average); beam search stays TT's raw softmax.
#[test]
fn calibration_temperature_reaches_pbs_only() {
    let hot = heads().with_temperatures(4.0, 4.0).unwrap();
    let run = |name: &str, params: &str, h: &decoders::ValueHeads| {
        let mut d = build_decoder(name, table(params)).unwrap();
        d.plan(&mut model(), h, &[0], &mut PlanRng::seed_from_u64(1))
            .unwrap()
            .1
    };
    let p = "horizon = 1\nbeam_width = 4\nn_expand = 2";
    assert_eq!(
        run("beam", p, &heads()).steps[0].returns,
        run("beam", p, &hot).steps[0].returns
    );
    let cold = run("pbs", p, &heads()).steps[0].returns.clone();
    let warm = run("pbs", p, &hot).steps[0].returns.clone();
    assert_ne!(cold, warm);
    let off = format!("{p}\ncalibrated = false");
    assert_eq!(run("pbs", &off, &hot).steps[0].returns, cold);
}

/// The plan's log-probability is the raw-softmax log-probability of every token the search
/// generated for it, computed here in closed form from the test model's logits: each action
/// `ln p_a - ln(1 + e^-30)`, each greedy reward and value `h - ln(e^h + 3 + e^-30)` with
/// `h = 2`, the greedy observation `6 - ln(e^6 + 3 + e^-30)`.
#[test]
fn plan_log_probability_is_the_raw_softmax_of_its_tokens() {
    let (p, _) = plan(
        "beam",
        "horizon = 2\nbeam_width = 4\nn_expand = 2\ncdf_act = \"none\"",
        3,
    );
    let probs = [0.1f64, 0.2, 0.32, 0.38];
    let stop = (-30f64).exp();
    let peaked = |h: f64| h - (h.exp() + 3.0 + stop).ln();
    let actions: f64 = [p.tokens[1], p.tokens[5]]
        .iter()
        .map(|a| probs[*a as usize].ln() - (1.0 + stop).ln())
        .sum();
    let expected = actions + 4.0 * peaked(HEIGHT) + peaked(6.0);
    assert!(
        (p.log_prob - expected).abs() < 1e-5,
        "{} against {expected}",
        p.log_prob
    );
}
