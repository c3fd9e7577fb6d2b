//! The model side of the framework: the Trajectory Transformer's token layout, and the
//! [`SequenceModel`] trait every decoder plans with.
//!
//! The exported-model contract is `docs/model-format.md`.

mod layout;
mod model;
pub mod testing;

pub use layout::Layout;
pub use model::{Logits, ModelError, SequenceModel, Token};
