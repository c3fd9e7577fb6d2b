//! The model side of the framework: the Trajectory Transformer's token layout, discretizer and
//! metadata, the [`SequenceModel`] trait every decoder plans with, and its ONNX Runtime
//! implementations: [`OnnxModel`] (ONNX Runtime, exact KV cache, TT's context cropping) and
//! [`NativeModel`] (computed in Rust with a tree of shared keys and values).
//!
//! The exported-model contract is `docs/model-format.md`.

mod crop;
mod discretizer;
mod layout;
mod metadata;
mod model;
mod native;
mod onnx;
mod slots;
mod softmax;
pub mod testing;

pub use crop::window_start;
pub use discretizer::{Discretizer, DiscretizerError};
pub use layout::Layout;
pub use metadata::{
    GraphFile, Graphs, ModelMetadata, Temperatures, FORMAT_VERSION, OLDEST_FORMAT_VERSION,
};
pub use model::{Logits, ModelError, ModelTimings, SequenceModel, Token};
pub use native::{native_kernels, NativeModel, NativeOptions};
pub use onnx::{runtime_version, OnnxModel, OnnxOptions, RefillStrategy, UncachedModel};
pub use softmax::{log_softmax, softmax, softmax_into};
