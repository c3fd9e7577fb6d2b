//! Loading a task's MuJoCo model once and sharing it: `MjModel` is read-only during simulation
//! and `Sync`, so every environment of a task holds the same `Arc<MjModel>` and only its own
//! `MjData`. Creating an environment from a loaded model costs one `mj_makeData`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use mujoco_rs::prelude::MjModel;

use crate::env::{Env, EnvSpec};
use crate::error::EnvError;
use crate::id::EnvId;
use crate::mujoco_env::LocomotionEnv;
use crate::spec::{task_spec, TaskSpec};

/// Environment variable that names Gymnasium's MuJoCo asset directory.
pub const ASSETS_ENV_VAR: &str = "PBS_GYM_ASSETS";

/// Gymnasium's time limit for all three tasks.
pub const DEFAULT_MAX_EPISODE_STEPS: usize = 1000;

/// Reads the asset directory from `PBS_GYM_ASSETS` at run time (never at build time, so a
/// binary does not carry the path of the machine it was built on).
pub fn assets_dir_from_env() -> Result<PathBuf, EnvError> {
    std::env::var_os(ASSETS_ENV_VAR)
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .ok_or(EnvError::AssetsDirUnset {
            var: ASSETS_ENV_VAR,
        })
}

/// A compiled task model with the constants derived from it, shared by its environments.
#[derive(Debug)]
pub(crate) struct TaskModel {
    pub id: EnvId,
    pub task: TaskSpec,
    pub model: Arc<MjModel>,
    pub init_qpos: Vec<f64>,
    pub spec_template: EnvSpec,
}

impl TaskModel {
    /// Loads `<assets_dir>/<task xml>` and checks that it has the task's shape.
    pub fn load(id: EnvId, assets_dir: &Path) -> Result<Self, EnvError> {
        let task = task_spec(id);
        let path = assets_dir.join(task.xml_file);
        if !path.is_file() {
            return Err(EnvError::MissingAsset { path });
        }
        let model = MjModel::from_xml(&path).map_err(|e| EnvError::ModelLoad {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let ffi = model.ffi();
        let (nq, nv, nu) = (ffi.nq as usize, ffi.nv as usize, ffi.nu as usize);
        if (nq, nv, nu) != (task.nq, task.nv, task.action_dim) {
            return Err(EnvError::ModelMismatch {
                path,
                task: id.to_string(),
                why: format!(
                    "model has nq={nq}, nv={nv}, nu={nu}; the task needs nq={}, nv={}, nu={}",
                    task.nq, task.nv, task.action_dim
                ),
            });
        }
        let ctrlrange = model.actuator_ctrlrange();
        let dt = ffi.opt.timestep * task.frame_skip as f64;
        let spec_template = EnvSpec {
            id,
            observation_dim: nq - 1 + nv,
            action_dim: nu,
            action_low: ctrlrange.iter().map(|r| r[0]).collect(),
            action_high: ctrlrange.iter().map(|r| r[1]).collect(),
            max_episode_steps: DEFAULT_MAX_EPISODE_STEPS,
            dt,
        };
        let init_qpos = model.qpos0().to_vec();
        tracing::debug!(%id, path = %path.display(), dt, "loaded MuJoCo model");
        Ok(TaskModel {
            id,
            task,
            model: Arc::new(model),
            init_qpos,
            spec_template,
        })
    }
}

/// Makes environments of one task from a model loaded once; cheap to clone and share between
/// threads (one factory, one environment per worker).
#[derive(Debug, Clone)]
pub struct EnvFactory {
    model: Arc<TaskModel>,
    max_episode_steps: usize,
}

impl EnvFactory {
    /// Loads the task's model from Gymnasium's asset directory.
    pub fn new(id: EnvId, assets_dir: impl AsRef<Path>) -> Result<Self, EnvError> {
        Ok(EnvFactory {
            model: Arc::new(TaskModel::load(id, assets_dir.as_ref())?),
            max_episode_steps: DEFAULT_MAX_EPISODE_STEPS,
        })
    }

    /// Sets the time limit (Gymnasium's `max_episode_steps`; 1000 by default).
    pub fn with_max_episode_steps(mut self, steps: usize) -> Result<Self, EnvError> {
        if steps == 0 {
            return Err(EnvError::ZeroTimeLimit);
        }
        self.max_episode_steps = steps;
        Ok(self)
    }

    /// Which task this factory makes.
    pub fn id(&self) -> EnvId {
        self.model.id
    }

    /// A new environment with its own simulation state, awaiting `reset`.
    pub fn make_locomotion(&self) -> LocomotionEnv {
        LocomotionEnv::new(Arc::clone(&self.model), self.max_episode_steps)
    }

    /// As `make_locomotion`, behind the trait.
    pub fn make(&self) -> Box<dyn Env + Send> {
        Box::new(self.make_locomotion())
    }
}

/// Loads the task's model and makes one environment (1000-step limit). Use `EnvFactory` to make
/// many environments of the same task without reloading the model.
pub fn make_env(id: EnvId, assets_dir: impl AsRef<Path>) -> Result<Box<dyn Env + Send>, EnvError> {
    Ok(EnvFactory::new(id, assets_dir)?.make())
}
