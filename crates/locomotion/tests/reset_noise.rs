//! Seeded resets: reproducible, seed-dependent, and with the noise distributions and scales of
//! Gymnasium's `reset_model` (compared against those formulas: HalfCheetah qpos U(-0.1, 0.1) and
//! qvel 0.1 N(0, 1); Hopper and Walker2d U(-5e-3, 5e-3) on both).

use locomotion::{Env, EnvFactory, EnvFamily, EnvId, EnvVersion, LocomotionEnv};

fn env(family: EnvFamily) -> LocomotionEnv {
    let assets = std::env::var("PBS_GYM_ASSETS").expect("PBS_GYM_ASSETS");
    EnvFactory::new(EnvId::new(family, EnvVersion::V5), assets)
        .unwrap()
        .make_locomotion()
}

#[test]
fn same_seed_same_start_different_seed_different_start() {
    for family in EnvFamily::ALL {
        let (mut a, mut b) = (env(family), env(family));
        let oa = a.reset(42);
        a.step(&vec![0.3; a.action_dim()]).unwrap();
        // Resetting again with the same seed gives the same start, whatever happened before.
        assert_eq!(a.reset(42), oa, "{family}");
        assert_eq!(b.reset(42), oa, "{family}");
        assert_eq!(a.qpos(), b.qpos());
        assert_eq!(a.qvel(), b.qvel());
        let oc = b.reset(43);
        assert!(
            oa.iter().zip(&oc).all(|(x, y)| x != y),
            "{family}: seeds 42 and 43 share an entry"
        );
    }
}

/// Deviations of qpos from the rest pose and qvel from zero, pooled over `n` seeded resets.
fn deviations(env: &mut LocomotionEnv, n: u64) -> (Vec<f64>, Vec<f64>) {
    let init: Vec<f64> = env.init_qpos().to_vec();
    let (mut dq, mut dv) = (Vec::new(), Vec::new());
    for seed in 0..n {
        env.reset(seed);
        dq.extend(env.qpos().iter().zip(&init).map(|(q, i)| q - i));
        dv.extend_from_slice(env.qvel());
    }
    (dq, dv)
}

fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

#[test]
fn hopper_and_walker_noise_is_uniform_5e_3() {
    for family in [EnvFamily::Hopper, EnvFamily::Walker2d] {
        let mut e = env(family);
        let (dq, dv) = deviations(&mut e, 2000);
        let s = 5e-3;
        for (name, x) in [("qpos", &dq), ("qvel", &dv)] {
            assert!(
                x.iter().all(|v| v.abs() <= s),
                "{family} {name} outside U(-s, s)"
            );
            let (mean, std) = mean_std(x);
            let sd = s / 3f64.sqrt();
            // n >= 12000 samples: the standard error of the mean is ~ sd / 110.
            assert!(mean.abs() < 0.05 * sd, "{family} {name} mean {mean}");
            assert!(
                (std / sd - 1.0).abs() < 0.03,
                "{family} {name} std {std} vs {sd}"
            );
            // Uniform, not concentrated: both tails are reached.
            assert!(x.iter().any(|&v| v > 0.95 * s) && x.iter().any(|&v| v < -0.95 * s));
        }
    }
}

#[test]
fn half_cheetah_noise_is_uniform_qpos_normal_qvel() {
    let mut e = env(EnvFamily::HalfCheetah);
    let (dq, dv) = deviations(&mut e, 2000);
    let s = 0.1;
    assert!(dq.iter().all(|v| v.abs() <= s));
    let (mq, sq) = mean_std(&dq);
    assert!(mq.abs() < 0.05 * s / 3f64.sqrt() && (sq / (s / 3f64.sqrt()) - 1.0).abs() < 0.03);
    let (mv, sv) = mean_std(&dv);
    assert!(mv.abs() < 0.05 * s, "qvel mean {mv}");
    assert!((sv / s - 1.0).abs() < 0.03, "qvel std {sv}");
    // Normal, not uniform: values beyond 2 sigma occur (about 4.6% of draws).
    let beyond = dv.iter().filter(|v| v.abs() > 2.0 * s).count() as f64 / dv.len() as f64;
    assert!(
        (beyond - 0.0455).abs() < 0.01,
        "fraction beyond 2 sigma {beyond}"
    );
}

#[test]
fn reset_observation_is_qpos_without_x_then_qvel() {
    let mut e = env(EnvFamily::HalfCheetah);
    let obs = e.reset(5);
    let expected: Vec<f64> = e.qpos()[1..].iter().chain(e.qvel()).copied().collect();
    assert_eq!(obs, expected);
    assert_eq!(obs.len(), 17);
    assert_eq!(e.elapsed_steps(), 0);
}
