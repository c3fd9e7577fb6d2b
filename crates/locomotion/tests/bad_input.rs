//! Misuse and instability give typed errors or the `Diverged` outcome, never a panic or a
//! silently continued episode.

use locomotion::{
    assets_dir_from_env, make_env, Env, EnvError, EnvFactory, EnvFamily, EnvId, EnvVersion,
    StepOutcome,
};

fn assets() -> String {
    std::env::var("PBS_GYM_ASSETS").expect("PBS_GYM_ASSETS")
}

fn hopper() -> Box<dyn Env + Send> {
    make_env("Hopper-v5".parse().unwrap(), assets()).unwrap()
}

#[test]
fn wrong_length_and_non_finite_actions_are_refused() {
    let mut env = hopper();
    env.reset(0);
    let err = env.step(&[0.0; 4]).unwrap_err();
    assert!(
        matches!(
            err,
            EnvError::ActionLength {
                expected: 3,
                got: 4,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("Hopper-v5"));
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e11] {
        let err = env.step(&[0.0, bad, 0.0]).unwrap_err();
        assert!(matches!(err, EnvError::BadAction { index: 1, .. }), "{err}");
    }
    let err = env.step_f32(&[0.0, 0.0, f32::NAN]).unwrap_err();
    assert!(matches!(err, EnvError::BadAction { index: 2, .. }), "{err}");
    // Refused actions did not advance the episode.
    assert_eq!(env.elapsed_steps(), 0);
    assert!(env.step(&[0.0; 3]).is_ok());
}

#[test]
fn stepping_before_reset_or_after_the_end_is_refused() {
    let mut env = hopper();
    assert!(matches!(env.step(&[0.0; 3]), Err(EnvError::NotReset)));
    env.reset(1);
    // Full-strength alternating actions topple the hopper within a few dozen steps.
    let mut outcome = StepOutcome::Running;
    for t in 0..1000 {
        let a = if t % 2 == 0 { 1.0 } else { -1.0 };
        outcome = env.step(&[a, -a, a]).unwrap().outcome;
        if outcome.is_done() {
            break;
        }
    }
    assert_eq!(outcome, StepOutcome::Terminated);
    let err = env.step(&[0.0; 3]).unwrap_err();
    assert!(matches!(
        err,
        EnvError::EpisodeOver {
            outcome: StepOutcome::Terminated
        }
    ));
}

#[test]
fn bad_states_are_refused() {
    let mut env = hopper();
    assert!(matches!(
        env.reset_to_state(&[0.0; 5], &[0.0; 6]),
        Err(EnvError::StateLength {
            what: "qpos",
            expected: 6,
            got: 5,
            ..
        })
    ));
    assert!(matches!(
        env.reset_to_state(
            &[0.0, 1.25, 0.0, 0.0, 0.0, 0.0],
            &[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0]
        ),
        Err(EnvError::BadState {
            what: "qvel",
            index: 2,
            ..
        })
    ));
}

/// A velocity above MuJoCo's bound makes MuJoCo flag the state and reset the data behind the
/// caller's back; the environment must report that as `Diverged`.
#[test]
fn unstable_simulation_ends_the_episode_as_diverged() {
    let mut env = make_env("HalfCheetah-v5".parse().unwrap(), assets()).unwrap();
    let mut qvel = vec![0.0; 9];
    qvel[3] = 5e10;
    let qpos = vec![0.0; 9];
    env.reset_to_state(&qpos, &qvel).unwrap();
    let step = env.step(&[0.0; 6]).unwrap();
    assert_eq!(step.outcome, StepOutcome::Diverged);
    assert!(step.reward.is_nan() && step.observation.iter().all(|x| x.is_nan()));
    assert!(!step.terminated && !step.truncated);
    assert!(matches!(
        env.step(&[0.0; 6]),
        Err(EnvError::EpisodeOver {
            outcome: StepOutcome::Diverged
        })
    ));
    // A fresh reset recovers.
    env.reset(0);
    assert_eq!(env.step(&[0.0; 6]).unwrap().outcome, StepOutcome::Running);
}

#[test]
fn time_limit_truncates_and_zero_limit_is_refused() {
    let id = EnvId::new(EnvFamily::HalfCheetah, EnvVersion::V4);
    let factory = EnvFactory::new(id, assets()).unwrap();
    assert!(matches!(
        factory.clone().with_max_episode_steps(0),
        Err(EnvError::ZeroTimeLimit)
    ));
    let mut env = factory.with_max_episode_steps(3).unwrap().make();
    env.reset(0);
    let outcomes: Vec<_> = (0..3).map(|_| env.step(&[0.0; 6]).unwrap()).collect();
    assert_eq!(outcomes[1].outcome, StepOutcome::Running);
    assert!(outcomes[2].truncated && !outcomes[2].terminated);
    assert_eq!(outcomes[2].outcome, StepOutcome::Truncated);
}

#[test]
fn missing_assets_are_named() {
    let dir = std::env::temp_dir().join("locomotion-no-assets");
    let err = make_env("Walker2d-v5".parse().unwrap(), &dir)
        .err()
        .unwrap();
    match &err {
        EnvError::MissingAsset { path } => assert!(path.ends_with("walker2d_v5.xml")),
        other => panic!("unexpected {other}"),
    }
    let v4 = make_env("Walker2d-v4".parse().unwrap(), &dir)
        .err()
        .unwrap();
    assert!(v4.to_string().contains("walker2d.xml"), "{v4}");
    // The variable is set for cargo processes by the set-up.
    assert_eq!(assets_dir_from_env().unwrap().to_str().unwrap(), assets());
}

#[test]
fn specs_match_gymnasium_spaces() {
    // Gymnasium: observation_space.shape, action_space.shape, dt.
    for (id, obs, act, dt) in [
        ("HalfCheetah-v5", 17, 6, 0.05),
        ("Hopper-v5", 11, 3, 0.008),
        ("Walker2d-v5", 17, 6, 0.008),
        ("Walker2d-v4", 17, 6, 0.008),
    ] {
        let env = make_env(id.parse().unwrap(), assets()).unwrap();
        let spec = env.spec();
        assert_eq!((spec.observation_dim, spec.action_dim), (obs, act), "{id}");
        assert_eq!(
            (spec.id.observation_dim(), spec.id.action_dim()),
            (obs, act)
        );
        assert!((spec.dt - dt).abs() < 1e-12, "{id}");
        assert_eq!(spec.max_episode_steps, 1000);
        assert!(spec.action_low.iter().all(|&l| l == -1.0));
        assert!(spec.action_high.iter().all(|&h| h == 1.0));
    }
}

#[test]
fn environments_run_on_worker_threads_sharing_one_model() {
    let factory = EnvFactory::new("Walker2d-v5".parse().unwrap(), assets()).unwrap();
    let returns: Vec<f64> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..2)
            .map(|_| {
                let f = factory.clone();
                s.spawn(move || {
                    let mut env = f.make();
                    env.reset(9);
                    (0..20).map(|_| env.step(&[0.1; 6]).unwrap().reward).sum()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(returns[0].to_bits(), returns[1].to_bits());
}
