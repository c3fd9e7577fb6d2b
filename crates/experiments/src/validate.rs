//! Seams through which the binary checks what this crate cannot know: which decoder kinds and
//! parameters exist (the decoders crate's registry) and whether a model fits its environment
//! (the model and env crates). Both run while a config loads, before any episode starts.

use std::path::Path;

use crate::model_runtime::ModelRuntime;

/// A decoder parameter problem, named by its dotted path inside the decoder's params table.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{message}", field.as_ref().map(|f| format!("`{f}`: ")).unwrap_or_default())]
pub struct ParamError {
    /// Dotted path inside `params` (e.g. `delta`, `filter.top_k`); `None` for the table as a whole.
    pub field: Option<String>,
    /// What is wrong, including allowed values or ranges.
    pub message: String,
}

impl ParamError {
    /// An error about one field.
    pub fn field(field: impl Into<String>, message: impl Into<String>) -> Self {
        ParamError {
            field: Some(field.into()),
            message: message.into(),
        }
    }
}

/// The decoder registry as this crate sees it: the decoder kinds, and the resolution of a
/// kind's parameter table (unknown fields, types, ranges, QP backend names) into its canonical
/// form: defaults filled in, numbers typed, so that one configuration has one table however it
/// is spelt. The resolved table is what runs record, hash into their ids and build from.
/// Implemented over the decoders crate's `Registry` by the `pbs` package.
pub trait DecoderValidator: Sync {
    /// Every accepted `kind`, listed in errors as the allowed values.
    fn kinds(&self) -> Vec<String>;
    /// Resolves one params table as written (after sweep values and environment overrides
    /// are applied); `Err` names the field and why.
    fn resolve(&self, kind: &str, params: &toml::Table) -> Result<toml::Table, ParamError>;
}

/// What a config loader learns about a model; its hash goes into run ids and records.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelInfo {
    /// A content hash of the exported model (metadata and graphs).
    pub hash: String,
}

/// Checks environment ids and that a model's layout (observation and action sizes, env id in
/// its metadata) matches its environment; implemented with the env and model crates.
pub trait EnvModelChecker: Sync {
    /// Every accepted environment id, listed in errors as the allowed values.
    fn env_ids(&self) -> Vec<String>;
    /// Inspects the model directory for `env`, as `runtime` will load it (a model the
    /// runtime cannot run is refused here); an `Err` explains the mismatch.
    fn check(&self, env: &str, model: &Path, runtime: ModelRuntime) -> Result<ModelInfo, String>;
}

/// The checks a config is validated with.
#[derive(Clone, Copy)]
pub struct Validators<'a> {
    /// Decoder kinds and parameters.
    pub decoders: &'a dyn DecoderValidator,
    /// Environments and models.
    pub models: &'a dyn EnvModelChecker,
}
