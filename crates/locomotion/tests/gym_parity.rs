//! Parity against Gymnasium 1.4.0 itself: episodes of random actions are replayed in
//! Gymnasium (`gym_reference.py`, run with the project's Python) from the same qpos/qvel, and
//! observations, rewards, terminated and truncated must be equal bit for bit.
//!
//! Per task (v5 and v4) 50 episodes, cycling through four action kinds: float64 in the control
//! range, float64 up to 2.5x outside it (MuJoCo clamps; the cost uses the raw action), float32 in
//! range and float32 outside it. Start states are this crate's seeded resets.
//! Episode lengths: HalfCheetah never terminates, so its random episodes are capped at 120 steps
//! and one episode runs the full 1000 steps into the time limit. Hopper and Walker2d random
//! episodes fall within tens of steps (they never reach 1000), so their truncation is tested by
//! giving some episodes a short time limit (on both sides) and their termination by the rest.

use std::path::PathBuf;
use std::process::Command;

use locomotion::{Env, EnvFactory, EnvFamily, EnvId, StepOutcome};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

const EPISODES_PER_TASK: usize = 50;
const CHEETAH_CAP: usize = 120;

fn hex_f64(values: &[f64]) -> String {
    values
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn hex_f32(values: &[f32]) -> String {
    values
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn unhex_f64(text: &str) -> Vec<f64> {
    let bytes: Vec<u8> = (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).unwrap())
        .collect();
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

/// Actions of one episode, in the precision it uses.
enum Actions {
    F64(Vec<Vec<f64>>),
    F32(Vec<Vec<f32>>),
}

/// One episode as run here.
struct Episode {
    id: EnvId,
    max_steps: usize,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    actions: Actions,
    obs0: Vec<f64>,
    observations: Vec<f64>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

fn plan_episode(id: EnvId, k: usize, action_dim: usize, rng: &mut ChaCha8Rng) -> (usize, Actions) {
    let (max_steps, len) = match id.family {
        EnvFamily::HalfCheetah if k == 0 => (1000, 1000),
        EnvFamily::HalfCheetah => (1000, CHEETAH_CAP),
        // A short limit for one in five episodes exercises truncation.
        _ if k % 5 == 1 => (3 + k % 7, 1000),
        _ => (1000, 1000),
    };
    let scale = if k.is_multiple_of(2) { 1.0 } else { 2.5 };
    let mut draw = || -scale + 2.0 * scale * rng.random::<f64>();
    let actions = if (k / 2).is_multiple_of(2) {
        Actions::F64(
            (0..len)
                .map(|_| (0..action_dim).map(|_| draw()).collect())
                .collect(),
        )
    } else {
        Actions::F32(
            (0..len)
                .map(|_| (0..action_dim).map(|_| draw() as f32).collect())
                .collect(),
        )
    };
    (max_steps, actions)
}

fn run_here(factory: &EnvFactory, id: EnvId, k: usize, rng: &mut ChaCha8Rng) -> Episode {
    let probe = factory.make_locomotion();
    let (max_steps, actions) = plan_episode(id, k, probe.spec().action_dim, rng);
    let mut env = factory
        .clone()
        .with_max_episode_steps(max_steps)
        .unwrap()
        .make();
    let obs0 = env.reset(1000 + k as u64);
    let (qpos, qvel) = (env.qpos().to_vec(), env.qvel().to_vec());
    let mut ep = Episode {
        id,
        max_steps,
        qpos,
        qvel,
        actions,
        obs0,
        observations: vec![],
        rewards: vec![],
        terminated: vec![],
        truncated: vec![],
    };
    let n = match &ep.actions {
        Actions::F64(a) => a.len(),
        Actions::F32(a) => a.len(),
    };
    for t in 0..n {
        let step = match &ep.actions {
            Actions::F64(a) => env.step(&a[t]),
            Actions::F32(a) => env.step_f32(&a[t]),
        }
        .unwrap();
        assert_ne!(step.outcome, StepOutcome::Diverged, "{id} episode {k}");
        ep.observations.extend_from_slice(&step.observation);
        ep.rewards.push(step.reward);
        ep.terminated.push(step.terminated);
        ep.truncated.push(step.truncated);
        if step.outcome.is_done() {
            break;
        }
    }
    ep
}

fn request(episodes: &[Episode]) -> Value {
    let list: Vec<Value> = episodes
        .iter()
        .map(|ep| {
            let (dtype, dim, actions) = match &ep.actions {
                Actions::F64(a) => ("f64", a[0].len(), hex_f64(&a.concat())),
                Actions::F32(a) => ("f32", a[0].len(), hex_f32(&a.concat())),
            };
            json!({
                "env_id": ep.id.to_string(),
                "max_episode_steps": ep.max_steps,
                "qpos": hex_f64(&ep.qpos),
                "qvel": hex_f64(&ep.qvel),
                "dtype": dtype,
                "action_dim": dim,
                "actions": actions,
            })
        })
        .collect();
    json!({ "episodes": list })
}

fn first_difference(a: &[f64], b: &[f64]) -> Option<usize> {
    (0..a.len().max(b.len()))
        .find(|&i| a.get(i).map(|x| x.to_bits()) != b.get(i).map(|x| x.to_bits()))
}

fn compare(ep: &Episode, k: usize, gym: &Value) {
    let what = format!("{} episode {k} (limit {})", ep.id, ep.max_steps);
    let obs0 = unhex_f64(gym["obs0"].as_str().unwrap());
    assert_eq!(
        first_difference(&ep.obs0, &obs0),
        None,
        "{what}: reset observation"
    );
    let flags = |key: &str| -> Vec<bool> {
        gym[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_bool().unwrap())
            .collect()
    };
    let rewards = unhex_f64(gym["rewards"].as_str().unwrap());
    assert_eq!(ep.rewards.len(), rewards.len(), "{what}: episode length");
    if let Some(t) = first_difference(&ep.rewards, &rewards) {
        panic!(
            "{what}: reward of step {t}: ours {:e}, Gymnasium {:e}",
            ep.rewards[t], rewards[t]
        );
    }
    let observations = unhex_f64(gym["observations"].as_str().unwrap());
    if let Some(i) = first_difference(&ep.observations, &observations) {
        let d = ep.obs0.len();
        panic!(
            "{what}: observation of step {} entry {}: ours {:e}, Gymnasium {:e}",
            i / d,
            i % d,
            ep.observations[i],
            observations[i]
        );
    }
    assert_eq!(ep.terminated, flags("terminated"), "{what}: terminated");
    assert_eq!(ep.truncated, flags("truncated"), "{what}: truncated");
}

#[test]
fn episodes_match_gymnasium_bit_for_bit() {
    let assets = std::env::var("PBS_GYM_ASSETS").expect("PBS_GYM_ASSETS (set by scripts/setup.sh)");
    let python = std::env::var("PBS_PYTHON").expect("PBS_PYTHON (set by scripts/setup.sh)");
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut episodes = Vec::new();
    for id in EnvId::ALL {
        let factory = EnvFactory::new(id, &assets).unwrap();
        for k in 0..EPISODES_PER_TASK {
            episodes.push((k, run_here(&factory, id, k, &mut rng)));
        }
    }

    // One directory per process: several test runs may share the target directory.
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("gym_parity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (req_path, resp_path) = (dir.join("request.json"), dir.join("response.json"));
    let eps: Vec<Episode> = episodes.into_iter().map(|(_, e)| e).collect();
    std::fs::write(&req_path, request(&eps).to_string()).unwrap();
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/gym_reference.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(&req_path)
        .arg(&resp_path)
        .output()
        .expect("run the Gymnasium reference script");
    assert!(
        out.status.success(),
        "gym_reference.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let response: Value = serde_json::from_slice(&std::fs::read(&resp_path).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(response["gymnasium"], "1.4.0");
    let gym_eps = response["episodes"].as_array().unwrap();
    assert_eq!(gym_eps.len(), eps.len());

    for (i, (ep, gym)) in eps.iter().zip(gym_eps).enumerate() {
        compare(ep, i % EPISODES_PER_TASK, gym);
    }

    // The episode ends the test claims to cover did occur.
    for id in EnvId::ALL {
        let of_task: Vec<&Episode> = eps.iter().filter(|e| e.id == id).collect();
        assert_eq!(of_task.len(), EPISODES_PER_TASK);
        let truncated = of_task
            .iter()
            .filter(|e| e.truncated.last() == Some(&true))
            .count();
        let terminated = of_task
            .iter()
            .filter(|e| e.terminated.last() == Some(&true))
            .count();
        assert!(truncated >= 1, "{id}: no episode reached its time limit");
        if id.family == EnvFamily::HalfCheetah {
            assert!(eps.iter().any(|e| e.id == id && e.rewards.len() == 1000));
        } else {
            assert!(
                terminated >= 10,
                "{id}: only {terminated} episodes terminated"
            );
        }
    }
}
