//! Locating, checksumming and hashing the files of an exported model.

use crate::metadata::{load_err, ModelMetadata};
use crate::ModelError;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};

/// The bytes of one graph file, read once for both checksum and session creation.
pub(crate) struct GraphBytes {
    pub path: PathBuf,
    pub bytes: Vec<u8>,
}

fn hex(digest: &[u8]) -> String {
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// Reads a graph file named by the metadata; with `verify`, checks it against the recorded
/// SHA-256 so that a truncated or swapped file is reported as such, not as a runtime failure.
fn read_graph(
    dir: &Path,
    file: &crate::metadata::GraphFile,
    verify: bool,
) -> Result<GraphBytes, ModelError> {
    let path = dir.join(&file.file);
    let bytes = std::fs::read(&path).map_err(|e| load_err(&path, e.to_string()))?;
    if verify {
        if let Some(want) = &file.sha256 {
            let got = hex(&Sha256::digest(&bytes));
            if !got.eq_ignore_ascii_case(want) {
                return Err(load_err(
                    &path,
                    format!("sha256 is {got}, but model.json records {want}: the file is corrupt or from another export"),
                ));
            }
        }
    }
    Ok(GraphBytes { path, bytes })
}

/// The provenance hash of a model: SHA-256 over `model.json` and its graphs (prefill, decode,
/// and extend when the format has one) and its weights file (format 4 on), each preceded by its
/// role and length, so that any change to weights or metadata changes the hash. Format 2 and 3
/// models hash as they always did.
fn model_hash(
    meta_bytes: &[u8],
    prefill: &GraphBytes,
    decode: &GraphBytes,
    extend: Option<&GraphBytes>,
    weights: Option<&GraphBytes>,
) -> String {
    let mut h = Sha256::new();
    let mut parts = vec![
        ("model.json", meta_bytes),
        ("prefill", &prefill.bytes[..]),
        ("decode", &decode.bytes[..]),
    ];
    if let Some(e) = extend {
        parts.push(("extend", &e.bytes[..]));
    }
    if let Some(w) = weights {
        parts.push(("weights", &w.bytes[..]));
    }
    for (role, bytes) in parts {
        h.update(role.as_bytes());
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(bytes);
    }
    hex(&h.finalize())
}

/// Every file of a model directory, checksummed, and the model hash over them.
pub(crate) struct ModelFiles {
    pub meta: ModelMetadata,
    pub prefill: GraphBytes,
    pub decode: GraphBytes,
    pub extend: Option<GraphBytes>,
    pub weights: Option<GraphBytes>,
    pub hash: String,
}

/// Reads `dir`'s `model.json` and every file it names (with `verify`, against its sha256), and
/// hashes them: the one place both runtimes get a model's hash from, so it is the same for both.
pub(crate) fn read_model(dir: &Path, verify: bool) -> Result<ModelFiles, ModelError> {
    let (meta_bytes, meta) = read_metadata(dir)?;
    let optional = |file: &Option<crate::metadata::GraphFile>| {
        file.as_ref()
            .map(|f| read_graph(dir, f, verify))
            .transpose()
    };
    let prefill = read_graph(dir, &meta.graphs.prefill, verify)?;
    let decode = read_graph(dir, &meta.graphs.decode, verify)?;
    let extend = optional(&meta.graphs.extend)?;
    let weights = optional(&meta.weights)?;
    let hash = model_hash(
        &meta_bytes,
        &prefill,
        &decode,
        extend.as_ref(),
        weights.as_ref(),
    );
    Ok(ModelFiles {
        meta,
        prefill,
        decode,
        extend,
        weights,
        hash,
    })
}

/// Reads `dir/model.json`, returning its bytes and parsed contents.
fn read_metadata(dir: &Path) -> Result<(Vec<u8>, ModelMetadata), ModelError> {
    let path = dir.join("model.json");
    let bytes = std::fs::read(&path).map_err(|e| load_err(&path, e.to_string()))?;
    let text =
        std::str::from_utf8(&bytes).map_err(|e| load_err(&path, format!("not UTF-8: {e}")))?;
    let meta = ModelMetadata::parse(text, &path)?;
    Ok((bytes, meta))
}
