//! The one error type of the crate: every way a caller can misuse an environment or a set-up
//! problem can stop one from loading, each naming what went wrong and why.

use std::path::PathBuf;

use crate::env::StepOutcome;

/// Why an environment could not be built, reset or stepped.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The name is not one of the supported environment ids.
    #[error("unknown environment id {given:?}; allowed values: {allowed}")]
    UnknownEnvId {
        /// The string that was given.
        given: String,
        /// The accepted spellings, comma separated.
        allowed: String,
    },
    /// The name is not one of the supported environment families.
    #[error("unknown environment family {given:?}; allowed values: {allowed}")]
    UnknownEnvFamily {
        /// The string that was given.
        given: String,
        /// The accepted spellings, comma separated.
        allowed: String,
    },
    /// The asset directory was asked for from the environment variable, which is not set.
    #[error(
        "environment variable {var} is not set; it must name Gymnasium's MuJoCo asset directory \
         (gymnasium/envs/mujoco/assets), which scripts/setup.sh records"
    )]
    AssetsDirUnset {
        /// The variable that was read.
        var: &'static str,
    },
    /// The model file of the task is not where the asset directory says it is.
    #[error(
        "model file {path} does not exist (is the asset directory Gymnasium's mujoco/assets?)"
    )]
    MissingAsset {
        /// The path that was looked for.
        path: PathBuf,
    },
    /// MuJoCo refused to compile the model file.
    #[error("MuJoCo could not load {path}: {message}")]
    ModelLoad {
        /// The model file.
        path: PathBuf,
        /// MuJoCo's own explanation.
        message: String,
    },
    /// The model compiled but does not have the shape the task needs (wrong file for the task).
    #[error("model {path} does not fit {task}: {why}")]
    ModelMismatch {
        /// The model file.
        path: PathBuf,
        /// The task it was loaded for.
        task: String,
        /// What does not fit.
        why: String,
    },
    /// An action with the wrong number of entries.
    #[error("action has {got} entries, {task} expects {expected}")]
    ActionLength {
        /// The task.
        task: String,
        /// The action dimension of the task.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// An action entry that MuJoCo cannot use: NaN, infinite, or so large that MuJoCo would
    /// silently zero every control of the step.
    #[error("action entry {index} is {value}, which is not a usable control (must be finite and |a| <= {limit:e})")]
    BadAction {
        /// Index of the first offending entry.
        index: usize,
        /// Its value.
        value: f64,
        /// The largest magnitude accepted.
        limit: f64,
    },
    /// A state vector with the wrong number of entries.
    #[error("{what} has {got} entries, {task} expects {expected}")]
    StateLength {
        /// `qpos` or `qvel`.
        what: &'static str,
        /// The task.
        task: String,
        /// The size the model needs.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A state entry that is not finite.
    #[error("{what}[{index}] is {value}; a state must be finite")]
    BadState {
        /// `qpos` or `qvel`.
        what: &'static str,
        /// Index of the first offending entry.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// `step` before the first `reset`.
    #[error("step called before reset")]
    NotReset,
    /// `step` after the episode ended; reset first.
    #[error("step called after the episode ended ({outcome:?}); reset first")]
    EpisodeOver {
        /// How the episode ended.
        outcome: StepOutcome,
    },
    /// A time limit of zero steps cannot run an episode.
    #[error("max_episode_steps must be at least 1")]
    ZeroTimeLimit,
}
