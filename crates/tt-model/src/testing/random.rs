//! Random Trajectory Transformers exported by the project's own exporter, for tests and benches.
//!
//! [`RandomTtModel`] runs `python -m tt.make_test_model` (randomly initialised weights, real
//! ONNX graphs and `model.json` written by `models/tt/export.py`) once per layout and reuses the
//! export while the exporter's sources are unchanged: the directory name hashes them with every
//! argument, so a changed export format is regenerated, never reused. It needs this repository's
//! `models/` sources and the Python of `scripts/setup.sh` in `PBS_PYTHON` (set for cargo by
//! `.cargo/config.toml`).

use std::path::{Path, PathBuf};
use std::process::Command;

/// Why a random test model could not be made.
#[derive(Debug, thiserror::Error)]
pub enum TestModelError {
    /// `PBS_PYTHON` is not set.
    #[error("PBS_PYTHON is not set: run scripts/setup.sh (it writes .cargo/config.toml)")]
    NoPython,
    /// Reading the exporter's sources or writing the model directory failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The exporter ran and failed.
    #[error("python -m tt.make_test_model {args}: {stderr}")]
    Export {
        /// Its arguments.
        args: String,
        /// What it printed on stderr.
        stderr: String,
    },
}

/// The repository root: this crate lives in `crates/tt-model`.
fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A random TT of a given layout; defaults: V = 100, 2 layers, 2 heads, 64 wide, seed 0, TT's
/// block size `10 D - 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct RandomTtModel {
    /// Observation dimensions K.
    pub observation_dim: usize,
    /// Action dimensions M.
    pub action_dim: usize,
    /// Bins per dimension V.
    pub vocab: usize,
    /// Transformer layers.
    pub layers: usize,
    /// Attention heads.
    pub heads: usize,
    /// Embedding width.
    pub embd: usize,
    /// Weight-initialisation seed.
    pub seed: u64,
}

impl RandomTtModel {
    /// A small model with `k` observation and `m` action dimensions.
    pub fn new(k: usize, m: usize) -> Self {
        RandomTtModel {
            observation_dim: k,
            action_dim: m,
            vocab: 100,
            layers: 2,
            heads: 2,
            embd: 64,
            seed: 0,
        }
    }

    /// TT's own size: 4 layers, 4 heads, 128 wide.
    pub fn tt_sized(k: usize, m: usize) -> Self {
        RandomTtModel {
            layers: 4,
            heads: 4,
            embd: 128,
            ..Self::new(k, m)
        }
    }

    /// The same model with `v` bins per dimension.
    pub fn vocab(self, v: usize) -> Self {
        RandomTtModel { vocab: v, ..self }
    }

    /// The same layout with `layers` x `heads` x `embd`.
    pub fn size(self, layers: usize, heads: usize, embd: usize) -> Self {
        RandomTtModel {
            layers,
            heads,
            embd,
            ..self
        }
    }

    /// The same model with another weight seed.
    pub fn seed(self, seed: u64) -> Self {
        RandomTtModel { seed, ..self }
    }

    fn args(&self) -> Vec<String> {
        [
            ("--observation-dim", self.observation_dim as u64),
            ("--action-dim", self.action_dim as u64),
            ("--vocab", self.vocab as u64),
            ("--layers", self.layers as u64),
            ("--heads", self.heads as u64),
            ("--embd", self.embd as u64),
            ("--seed", self.seed),
        ]
        .iter()
        .flat_map(|(k, v)| [k.to_string(), v.to_string()])
        .collect()
    }

    /// The model directory under `base` (made on first use): `base/tt-k{K}-m{M}-{key}`, the key
    /// hashing the exporter's sources and every argument. The export goes to a temporary
    /// directory renamed into place, so concurrent test processes never see a partial model.
    pub fn make_in(&self, base: &Path) -> Result<PathBuf, TestModelError> {
        let root = repo_root();
        let args = self.args();
        let mut hasher = std::collections::hash_map::DefaultHasher::new();
        for f in ["model.py", "export.py", "make_test_model.py"] {
            let path = root.join("models/tt").join(f);
            let src = std::fs::read(&path).map_err(|source| TestModelError::Io { path, source })?;
            std::hash::Hash::hash(&src, &mut hasher);
        }
        std::hash::Hash::hash(&args, &mut hasher);
        let key = std::hash::Hasher::finish(&hasher);
        let dir = base.join(format!(
            "tt-k{}-m{}-{key:016x}",
            self.observation_dim, self.action_dim
        ));
        if dir.join("model.json").exists() {
            return Ok(dir);
        }
        let python = std::env::var_os("PBS_PYTHON").ok_or(TestModelError::NoPython)?;
        let tmp = base.join(format!(
            ".tmp-tt-{key:016x}-{}-{:?}",
            std::process::id(),
            std::thread::current().id()
        ));
        let out = Command::new(python)
            .current_dir(&root)
            .env("PYTHONPATH", "models")
            .args(["-m", "tt.make_test_model", "--out"])
            .arg(&tmp)
            .args(&args)
            .output()
            .map_err(|source| TestModelError::Io {
                path: root.clone(),
                source,
            })?;
        if !out.status.success() {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(TestModelError::Export {
                args: args.join(" "),
                stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
            });
        }
        match std::fs::rename(&tmp, &dir) {
            Ok(()) => Ok(dir),
            // Another process finished the same export first: use its copy.
            Err(_) if dir.join("model.json").exists() => {
                let _ = std::fs::remove_dir_all(&tmp);
                Ok(dir)
            }
            Err(source) => Err(TestModelError::Io { path: dir, source }),
        }
    }
}
