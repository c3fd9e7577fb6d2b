//! The process-wide ONNX Runtime environment (ort allows exactly one per process).

use crate::ModelError;
use ort::environment::Environment;
use std::sync::OnceLock;

static ENVIRONMENT: OnceLock<Result<Environment, String>> = OnceLock::new();

/// The environment, created on first use from the library named by `ORT_DYLIB_PATH`. A failure
/// is remembered, so every later load reports the same cause instead of a confusing second one.
pub(crate) fn environment() -> Result<&'static Environment, ModelError> {
    ENVIRONMENT
        .get_or_init(create)
        .as_ref()
        .map_err(|e| ModelError::Runtime(e.clone()))
}

fn create() -> Result<Environment, String> {
    let path = std::env::var("ORT_DYLIB_PATH").map_err(|_| {
        "ORT_DYLIB_PATH is not set: point it at libonnxruntime.so (scripts/setup.sh writes it into \
         .cargo/config.toml)"
            .to_string()
    })?;
    let builder = ort::init_from(&path)
        .map_err(|e| format!("cannot load ONNX Runtime from ORT_DYLIB_PATH={path}: {e}"))?;
    builder
        .with_name("tt-model")
        .build()
        .map_err(|e| format!("cannot create the ONNX Runtime environment: {e}"))
}
