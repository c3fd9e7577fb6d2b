//! Steps per second of each locomotion task, this crate against Gymnasium in Python, measured in
//! one run on the same machine: `cargo bench --bench locomotion`.
//!
//! Both sides step with pre-drawn float32 actions uniform in [-1, 1], one thread, resetting when
//! an episode ends; each figure is the best of `LOCOMOTION_BENCH_REPEATS` (3) runs of
//! `LOCOMOTION_BENCH_STEPS` (50,000) steps, the two sides taking turns. Rates are given per
//! second of wall-clock time and per second of the stepping thread's CPU time (Linux; the latter
//! stays comparable when other jobs share the cores). Needs PBS_GYM_ASSETS and PBS_PYTHON (set
//! for cargo by scripts/setup.sh).

use std::collections::HashMap;
use std::process::Command;
use std::time::Instant;

use locomotion::{EnvFactory, EnvId};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Best rates seen: (wall-clock, CPU time) steps per second.
#[derive(Clone, Copy, Default)]
struct Rates {
    wall: f64,
    cpu: Option<f64>,
}

impl Rates {
    fn keep_best(&mut self, other: Rates) {
        self.wall = self.wall.max(other.wall);
        self.cpu = match (self.cpu, other.cpu) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
    }
}

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// CPU time this thread has run, in seconds (the scheduler's own account; Linux only).
fn thread_cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

fn rust_rates(factory: &EnvFactory, steps: usize, seed: u64) -> Rates {
    let mut env = factory.make();
    let dim = env.action_dim();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let actions: Vec<f32> = (0..steps * dim)
        .map(|_| (-1.0 + 2.0 * rng.random::<f64>()) as f32)
        .collect();
    let mut episode_seed = seed * 1_000_003;
    env.reset(episode_seed);
    let (start, start_cpu) = (Instant::now(), thread_cpu_seconds());
    for action in actions.chunks_exact(dim) {
        let step = env.step_f32(action).expect("valid action");
        if step.outcome.is_done() {
            episode_seed += 1;
            env.reset(episode_seed);
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let cpu = start_cpu
        .zip(thread_cpu_seconds())
        .map(|(a, b)| steps as f64 / (b - a));
    Rates {
        wall: steps as f64 / wall,
        cpu,
    }
}

fn gymnasium_rates(ids: &[EnvId], steps: usize) -> Result<HashMap<String, Rates>, String> {
    let python = std::env::var("PBS_PYTHON").map_err(|_| "PBS_PYTHON is not set".to_string())?;
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/crates/locomotion/bench/gym_speed.py"
    );
    let out = Command::new(python)
        .arg(script)
        .args(["--steps", &steps.to_string(), "--repeats", "1"])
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
        let wall = v["steps_per_s"].as_f64().ok_or("missing steps_per_s")?;
        let cpu = v["cpu_steps_per_s"].as_f64();
        rates.insert(id, Rates { wall, cpu });
    }
    Ok(rates)
}

fn cell(x: Option<f64>) -> String {
    x.map_or("n/a".into(), |v| format!("{v:.0}"))
}

fn ratio(a: Option<f64>, b: Option<f64>) -> String {
    a.zip(b)
        .map_or("n/a".into(), |(a, b)| format!("{:.2}x", a / b))
}

fn main() {
    // `cargo test --benches` runs bench binaries without `--bench`; only `cargo bench` measures.
    if !std::env::args().any(|a| a == "--bench") {
        return;
    }
    let steps = env_usize("LOCOMOTION_BENCH_STEPS", 50_000);
    let repeats = env_usize("LOCOMOTION_BENCH_REPEATS", 3).max(1);
    let assets = std::env::var("PBS_GYM_ASSETS").expect("PBS_GYM_ASSETS is not set");
    let ids = &EnvId::ALL[..3];
    let factories: Vec<EnvFactory> = ids
        .iter()
        .map(|&id| EnvFactory::new(id, &assets).expect("load model"))
        .collect();

    // Rust and Python take turns, one repeat each, so that both see the same machine load.
    let mut rust = vec![Rates::default(); ids.len()];
    let mut gym: HashMap<String, Rates> = HashMap::new();
    for r in 0..repeats {
        for (best, factory) in rust.iter_mut().zip(&factories) {
            best.keep_best(rust_rates(factory, steps, r as u64));
        }
        match gymnasium_rates(ids, steps) {
            Ok(rates) => {
                for (id, rate) in rates {
                    gym.entry(id).or_default().keep_best(rate);
                }
            }
            Err(e) => eprintln!("Gymnasium side failed: {e}"),
        }
    }

    println!("\nlocomotion: steps/s, 1 thread, best of {repeats} x {steps} steps");
    println!(
        "| env | Rust (wall) | Gymnasium (wall) | ratio | Rust (CPU) | Gymnasium (CPU) | ratio |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for (&id, r) in ids.iter().zip(&rust) {
        let g = gym.get(&id.to_string()).copied();
        let (gw, gc) = (g.map(|g| g.wall), g.and_then(|g| g.cpu));
        println!(
            "| {id} | {} | {} | {} | {} | {} | {} |",
            cell(Some(r.wall)),
            cell(gw),
            ratio(Some(r.wall), gw),
            cell(r.cpu),
            cell(gc),
            ratio(r.cpu, gc)
        );
    }
}
