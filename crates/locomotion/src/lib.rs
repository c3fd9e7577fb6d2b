//! HalfCheetah, Hopper and Walker2d on the real MuJoCo library, reproducing Gymnasium 1.4.0's
//! `-v5` (and `-v4`) environments step for step: same model files, frame skip, observation,
//! reward, termination and 1000-step time limit, so observations, rewards and episode ends equal
//! Gymnasium's bit for bit from the same state. Reset noise comes from the crate's own seeded
//! generator. Also holds D4RL's score normalisation.
//!
//! ```no_run
//! use locomotion::{assets_dir_from_env, make_env, Env, EnvId};
//! let id: EnvId = "Hopper-v5".parse()?;
//! let mut env = make_env(id, assets_dir_from_env()?)?;
//! let _obs = env.reset(7);
//! let step = env.step(&[0.0, 0.0, 0.0])?;
//! println!("{} {:?}", step.reward, step.outcome);
//! # Ok::<(), locomotion::EnvError>(())
//! ```

#![warn(missing_docs)]

mod d4rl;
mod env;
mod error;
mod id;
mod mujoco_env;
mod mujoco_model;
mod noise;
mod reward;
mod spec;

pub use d4rl::{d4rl_normalized_score, d4rl_reference, D4rlReference};
pub use env::{Env, EnvSpec, Step, StepOutcome};
pub use error::EnvError;
pub use id::{EnvFamily, EnvId, EnvVersion};
pub use mujoco_env::LocomotionEnv;
pub use mujoco_model::{
    assets_dir_from_env, make_env, EnvFactory, ASSETS_ENV_VAR, DEFAULT_MAX_EPISODE_STEPS,
};
