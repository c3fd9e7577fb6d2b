//! Loaded models shared by the episode workers: a model is loaded (files, checksums, and for
//! ONNX Runtime its sessions and probe run) once per worker that needs it and handed back after
//! the episode, so episodes do not pay for loading and concurrent episodes never share one.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use experiments::ModelRuntime;
use tt_model::{ModelMetadata, NativeModel, NativeOptions, OnnxModel, OnnxOptions, SequenceModel};

/// A model loaded on one of the two runtimes.
#[derive(Debug)]
pub enum LoadedModel {
    /// ONNX Runtime sessions over the exported graphs.
    Onnx(OnnxModel),
    /// The native forward pass over the exported weights.
    Native(NativeModel),
}

/// The options ONNX Runtime models load with at `threads` intra-op threads (what the records'
/// provenance describes).
pub fn onnx_options(threads: usize) -> OnnxOptions {
    OnnxOptions {
        intra_threads: threads.max(1),
        ..OnnxOptions::default()
    }
}

impl LoadedModel {
    /// Loads `dir` on `runtime` with `threads` threads per pass.
    pub fn load(dir: &Path, runtime: ModelRuntime, threads: usize) -> Result<Self, String> {
        let threads = threads.max(1);
        let loaded = match runtime {
            ModelRuntime::Onnx => {
                OnnxModel::load(dir, onnx_options(threads)).map(LoadedModel::Onnx)
            }
            ModelRuntime::Native => NativeModel::load(
                dir,
                NativeOptions {
                    threads,
                    ..NativeOptions::default()
                },
            )
            .map(LoadedModel::Native),
        };
        loaded.map_err(|e| format!("loading model {} on {runtime}: {e}", dir.display()))
    }

    /// The model as the planner drives it.
    pub fn sequence_model(&mut self) -> &mut dyn SequenceModel {
        match self {
            LoadedModel::Onnx(m) => m,
            LoadedModel::Native(m) => m,
        }
    }

    /// Its `model.json`.
    pub fn metadata(&self) -> &ModelMetadata {
        match self {
            LoadedModel::Onnx(m) => m.metadata(),
            LoadedModel::Native(m) => m.metadata(),
        }
    }

    /// Its content hash (the same on both runtimes).
    pub fn model_hash(&self) -> &str {
        match self {
            LoadedModel::Onnx(m) => m.model_hash(),
            LoadedModel::Native(m) => m.model_hash(),
        }
    }

    fn dir(&self) -> &Path {
        match self {
            LoadedModel::Onnx(m) => m.dir(),
            LoadedModel::Native(m) => m.dir(),
        }
    }
}

/// Idle loaded models by directory, all on one runtime.
#[derive(Debug)]
pub struct ModelPool {
    runtime: ModelRuntime,
    threads: usize,
    idle: Mutex<HashMap<PathBuf, Vec<LoadedModel>>>,
}

impl ModelPool {
    /// An empty pool whose models load on `runtime` with `threads` threads per pass.
    pub fn new(runtime: ModelRuntime, threads: usize) -> Self {
        ModelPool {
            runtime,
            threads: threads.max(1),
            idle: Mutex::new(HashMap::new()),
        }
    }

    /// The runtime every model of the pool loads on.
    pub fn runtime(&self) -> ModelRuntime {
        self.runtime
    }

    /// An idle model of `dir`, or a freshly loaded one; its hash must be `hash` (the hash the
    /// config was validated with), so a model changed on disk mid-experiment is refused.
    pub fn take(&self, dir: &Path, hash: &str) -> Result<LoadedModel, String> {
        let idle = self
            .idle
            .lock()
            .map_err(|_| "model pool lock poisoned by a panicked episode".to_string())?
            .get_mut(dir)
            .and_then(Vec::pop);
        let model = match idle {
            Some(m) => m,
            None => LoadedModel::load(dir, self.runtime, self.threads)?,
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
    pub fn give_back(&self, model: LoadedModel) {
        if let Ok(mut idle) = self.idle.lock() {
            idle.entry(model.dir().to_path_buf())
                .or_default()
                .push(model);
        }
    }
}
