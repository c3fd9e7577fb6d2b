//! Loaded ONNX models shared by the episode workers: a model is loaded (sessions, checksums,
//! probe run) once per worker that needs it and handed back after the episode, so episodes
//! do not pay for loading and concurrent episodes never share a session.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use tt_model::{OnnxModel, OnnxOptions};

/// Idle loaded models by directory.
#[derive(Debug)]
pub struct ModelPool {
    options: OnnxOptions,
    idle: Mutex<HashMap<PathBuf, Vec<OnnxModel>>>,
}

impl ModelPool {
    /// An empty pool whose models load with `options`.
    pub fn new(options: OnnxOptions) -> Self {
        ModelPool {
            options,
            idle: Mutex::new(HashMap::new()),
        }
    }

    /// The options every model of the pool loads with.
    pub fn options(&self) -> &OnnxOptions {
        &self.options
    }

    /// An idle model of `dir`, or a freshly loaded one; its hash must be `hash` (the hash the
    /// config was validated with), so a model changed on disk mid-experiment is refused.
    pub fn take(&self, dir: &Path, hash: &str) -> Result<OnnxModel, String> {
        let idle = self
            .idle
            .lock()
            .map_err(|_| "model pool lock poisoned by a panicked episode".to_string())?
            .get_mut(dir)
            .and_then(Vec::pop);
        let model = match idle {
            Some(m) => m,
            None => OnnxModel::load(dir, self.options.clone())
                .map_err(|e| format!("loading model {}: {e}", dir.display()))?,
        };
        if model.model_hash() != hash {
            return Err(format!(
                "model {} has hash {} but the experiment was validated with {hash}: it changed \
                 on disk",
                dir.display(),
                model.model_hash()
            ));
        }
        Ok(model)
    }

    /// Returns a model for reuse by a later episode.
    pub fn give_back(&self, model: OnnxModel) {
        if let Ok(mut idle) = self.idle.lock() {
            idle.entry(model.dir().to_path_buf())
                .or_default()
                .push(model);
        }
    }
}
