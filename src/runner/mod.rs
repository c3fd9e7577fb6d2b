//! The real episode runner (MuJoCo env + ONNX Trajectory Transformer + decoder in TT's closed
//! loop) and the config-time validators, plugged into the `experiments` crate's seams.

mod episode;
mod episode_metrics;
mod models;
mod task;
mod validators;
mod versions;

pub use task::TaskRunner;
pub use validators::{ModelChecker, RegistryValidator};
