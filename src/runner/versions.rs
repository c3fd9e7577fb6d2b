//! The ONNX Runtime version as records name it.

/// The release the loaded ONNX Runtime library reports itself (`GetVersionString`), with the
/// commit of its build string as earlier records have it (`1.31.1 (6af1a93)`); `unknown` (with
/// a warning) when the library cannot be loaded or asked.
pub(super) fn onnxruntime_version() -> String {
    let release = match tt_model::runtime_version() {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!(error = %e, "ONNX Runtime version unknown");
            return experiments::provenance::UNKNOWN.to_string();
        }
    };
    let commit = ort::info()
        .split([',', ' '])
        .find_map(|part| part.strip_prefix("git-commit-id="));
    match commit {
        Some(c) => format!("{release} ({c})"),
        None => release,
    }
}
