//! Steps per second of each locomotion task, this crate against Gymnasium in Python, measured in
//! one run on the same machine: `cargo bench --bench locomotion`.
//!
//! Both sides step with pre-drawn float32 actions uniform in [-1, 1], one thread, resetting when
//! an episode ends; each figure is the best of `LOCOMOTION_BENCH_REPEATS` (3) runs of
//! `LOCOMOTION_BENCH_STEPS` (50,000) steps. Needs PBS_GYM_ASSETS and PBS_PYTHON (set for cargo by
//! scripts/setup.sh).

use std::collections::HashMap;
use std::process::Command;
use std::time::Instant;

use locomotion::{EnvFactory, EnvId};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn rust_steps_per_second(factory: &EnvFactory, steps: usize, seed: u64) -> f64 {
    let mut env = factory.make();
    let dim = env.action_dim();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let actions: Vec<f32> = (0..steps * dim)
        .map(|_| (-1.0 + 2.0 * rng.random::<f64>()) as f32)
        .collect();
    let mut episode_seed = seed * 1_000_003;
    env.reset(episode_seed);
    let start = Instant::now();
    for action in actions.chunks_exact(dim) {
        let step = env.step_f32(action).expect("valid action");
        if step.outcome.is_done() {
            episode_seed += 1;
            env.reset(episode_seed);
        }
    }
    steps as f64 / start.elapsed().as_secs_f64()
}

fn gymnasium_steps_per_second(
    ids: &[EnvId],
    steps: usize,
    repeats: usize,
) -> Result<HashMap<String, f64>, String> {
    let python = std::env::var("PBS_PYTHON").map_err(|_| "PBS_PYTHON is not set".to_string())?;
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/crates/locomotion/bench/gym_speed.py"
    );
    let out = Command::new(python)
        .arg(script)
        .args(["--steps", &steps.to_string()])
        .args(["--repeats", &repeats.to_string()])
        .args(ids.iter().map(|id| id.to_string()))
        .output()
        .map_err(|e| format!("could not run {script}: {e}"))?;
    if !out.status.success() {
        return Err(String::from_utf8_lossy(&out.stderr).into_owned());
    }
    let mut rates = HashMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| e.to_string())?;
        let id = v["env"].as_str().ok_or("missing env")?.to_string();
        rates.insert(id, v["steps_per_s"].as_f64().ok_or("missing steps_per_s")?);
    }
    Ok(rates)
}

fn main() {
    // `cargo test --benches` runs bench binaries with no arguments besides --bench; only a real
    // `cargo bench` run measures.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let steps = env_usize("LOCOMOTION_BENCH_STEPS", 50_000);
    let repeats = env_usize("LOCOMOTION_BENCH_REPEATS", 3).max(1);
    let assets = std::env::var("PBS_GYM_ASSETS").expect("PBS_GYM_ASSETS is not set");
    let ids = &EnvId::ALL[..3];

    let mut rust = Vec::new();
    for &id in ids {
        let factory = EnvFactory::new(id, &assets).expect("load model");
        let best = (0..repeats as u64)
            .map(|r| rust_steps_per_second(&factory, steps, r))
            .fold(0.0, f64::max);
        rust.push(best);
    }
    let gym = gymnasium_steps_per_second(ids, steps, repeats).unwrap_or_else(|e| {
        eprintln!("Gymnasium side failed: {e}");
        HashMap::new()
    });

    println!("\nlocomotion: steps/s, 1 thread, best of {repeats} x {steps} steps");
    println!(
        "| {:<15} | {:>12} | {:>16} | {:>6} |",
        "env", "Rust", "Gymnasium (Py)", "ratio"
    );
    println!("|{:-<17}|{:->14}|{:->18}|{:->8}|", "", "", "", "");
    for (&id, &r) in ids.iter().zip(&rust) {
        let g = gym.get(&id.to_string()).copied();
        let (gs, ratio) = match g {
            Some(g) => (format!("{g:.0}"), format!("{:.2}x", r / g)),
            None => ("n/a".into(), "n/a".into()),
        };
        println!(
            "| {:<15} | {:>12.0} | {:>16} | {:>6} |",
            id.to_string(),
            r,
            gs,
            ratio
        );
    }
}
