//! Shared fixtures: a scratch directory with two synthetic model directories and a config.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

pub const BASE: &str = r#"name = "demo"
output = "out"
threads = 2
episode_length = 20
seeds = [0, 1, 2]

[[env]]
id = "HalfCheetah-v5"
dataset = "halfcheetah-medium"
model = "models/hc"

[[env]]
id = "Hopper-v5"
dataset = "hopper-medium"
model = "models/hop"

[[decoder]]
name = "beam"
kind = "beam"
params = { beam_width = 4 }

[[decoder]]
name = "pbs"
kind = "pbs"
[decoder.params]
beam_width = 4
delta = 1.0
alpha = 0.5
backend = "clarabel"

[sweep]
pbs.delta = [0.1, 1.0, 10.0]
pbs.alpha = [0.25, 0.75]
"#;

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A fresh directory under the target dir (world-traversable, unlike a 0700 temp dir).
pub fn scratch(name: &str) -> PathBuf {
    let base = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let dir = base.join(format!("{name}-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Writes the model directories and `config.toml` into `dir`; returns the config path.
pub fn setup(dir: &Path, config: &str) -> PathBuf {
    for (m, env) in [
        ("hc", "HalfCheetah-v5"),
        ("hop", "Hopper-v5"),
        ("walker", "Walker2d-v5"),
    ] {
        let d = dir.join("models").join(m);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("model.json"), format!("{{\"env\": \"{env}\"}}")).unwrap();
    }
    let path = dir.join("config.toml");
    std::fs::write(&path, config).unwrap();
    path
}

/// Counts, per run id, the complete records lines in every records file of `output`.
pub fn raw_counts(output: &Path) -> std::collections::BTreeMap<String, usize> {
    let mut counts = std::collections::BTreeMap::new();
    for f in experiments::store::record_files(output).unwrap() {
        for r in experiments::store::read_file(&f).unwrap() {
            *counts.entry(r.run_id).or_insert(0) += 1;
        }
    }
    counts
}
