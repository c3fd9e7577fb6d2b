//! The runner the experiments crate drives: it caches env factories and loaded models across
//! episodes, plays each episode ([`super::episode::play`]) and names the versions of what it
//! runs on for the records.

use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;

use decoders::Registry;
use experiments::{EpisodeObserver, EpisodeResult, EpisodeRunner, ModelRuntime, RunError, RunSpec};
use locomotion::{EnvFactory, EnvId};

use super::episode::play;
use super::models::{onnx_options, ModelPool};
use super::versions::onnxruntime_version;

/// Plays episodes of any registered env with any exported model and any decoder of its
/// [`Registry`], on one model runtime. Shared by all worker threads: MuJoCo models and loaded
/// models are loaded once and reused, each episode gets its own simulation state, decoder and
/// generator.
#[derive(Debug)]
pub struct TaskRunner<'a> {
    registry: &'a Registry,
    assets: std::path::PathBuf,
    envs: Mutex<HashMap<EnvId, EnvFactory>>,
    models: ModelPool,
    threads: usize,
}

impl<'a> TaskRunner<'a> {
    /// A runner building decoders with `registry`, reading MuJoCo assets from `assets`, whose
    /// models run on `runtime` with `threads` threads each (ONNX Runtime's intra-op threads, or
    /// the native pass's; 1 when several episodes run at once, so they do not oversubscribe).
    pub fn new(
        registry: &'a Registry,
        assets: std::path::PathBuf,
        runtime: ModelRuntime,
        threads: usize,
    ) -> Self {
        TaskRunner {
            registry,
            assets,
            envs: Mutex::new(HashMap::new()),
            models: ModelPool::new(runtime, threads),
            threads: threads.max(1),
        }
    }

    fn factory(&self, id: EnvId) -> Result<EnvFactory, RunError> {
        let mut envs = self
            .envs
            .lock()
            .map_err(|_| RunError::new("env factory lock poisoned by a panicked episode"))?;
        if let Some(f) = envs.get(&id) {
            return Ok(f.clone());
        }
        let f = EnvFactory::new(id, &self.assets)
            .map_err(|e| RunError::new(format!("loading {id}: {e}")))?;
        envs.insert(id, f.clone());
        Ok(f)
    }
}

impl EpisodeRunner for TaskRunner<'_> {
    fn run_episode(
        &self,
        spec: &RunSpec,
        observer: &mut dyn EpisodeObserver,
    ) -> Result<EpisodeResult, RunError> {
        if spec.runtime != self.models.runtime() {
            return Err(RunError::new(format!(
                "run {} plays on {} but this runner loads models on {}",
                spec.run_id,
                spec.runtime,
                self.models.runtime()
            )));
        }
        let id: EnvId = spec
            .env
            .parse()
            .map_err(|e| RunError::new(format!("env {:?}: {e}", spec.env)))?;
        // The config's episode length is the time limit (Gymnasium's `max_episode_steps`).
        let steps = usize::try_from(spec.episode_length).map_err(|_| {
            RunError::new(format!("episode_length {} too large", spec.episode_length))
        })?;
        let mut env = self
            .factory(id)?
            .with_max_episode_steps(steps)
            .map_err(|e| RunError::new(format!("{id}: {e}")))?
            .make();
        let mut model = self
            .models
            .take(&spec.model, &spec.model_hash)
            .map_err(RunError::new)?;
        let result = play(self.registry, spec, id, &mut *env, &mut model, observer);
        self.models.give_back(model);
        result
    }

    fn versions(&self) -> BTreeMap<String, String> {
        let mut v = BTreeMap::new();
        v.insert("pbs".into(), env!("CARGO_PKG_VERSION").into());
        // HEAD (and whether tracked files differed) when the binary's build script last ran.
        v.insert("pbs_build".into(), env!("PBS_BUILD_COMMIT").into());
        v.insert("mujoco".into(), mujoco_rs::mujoco_version().to_string());
        v.insert("model_runtime".into(), self.models.runtime().to_string());
        match self.models.runtime() {
            ModelRuntime::Onnx => {
                v.insert("onnxruntime".into(), onnxruntime_version());
                // The records were found identical at 1 and 2 threads (tests/thread_count.rs);
                // the count stays recorded so a rerun can use the same one.
                v.insert("onnxruntime_intra_threads".into(), self.threads.to_string());
                // How cache re-fills ran: the paths agree only to float rounding. With a format
                // 3 model (its hash is in the record) the prefix tree's unbranched stretches run
                // as extend passes.
                let options = onnx_options(self.threads);
                let extend = if options.extend { "on" } else { "off" };
                v.insert(
                    "refill".into(),
                    format!("{} extend={extend}", options.refill),
                );
            }
            ModelRuntime::Native => {
                // Every row is computed the same way at any count (tests/native_parity.rs).
                v.insert("native_threads".into(), self.threads.to_string());
                v.insert("refill".into(), "prefix-tree (native)".into());
                // The same bits either way (tests/native_parity.rs); which one ran is recorded.
                let kernels = tt_model::native_kernels(&tt_model::NativeOptions::default());
                v.insert("native_kernels".into(), kernels.into());
            }
        }
        v
    }
}
