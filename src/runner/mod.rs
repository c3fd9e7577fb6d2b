//! The real episode runner (MuJoCo env + ONNX Trajectory Transformer + decoder in TT's closed
//! loop) and the config-time validators, plugged into the `experiments` crate's seams.

mod episode;
mod models;
mod validators;

pub use episode::TaskRunner;
pub use validators::{ModelChecker, RegistryValidator};
