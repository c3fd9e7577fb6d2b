//! `manifest.json`: the experiment as resolved, with code provenance, next to its records. Paths
//! inside a git checkout are written relative to its root, whatever the working directory.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use serde_json::json;

use crate::config::Experiment;
use crate::error::ExperimentError;
use crate::plan::RunSpec;
use crate::provenance::checkout_path;
use crate::store::sync_dir;

/// Writes `<output>/manifest.json` atomically (temp file + rename), so concurrent shards
/// sharing an output directory never leave a half-written manifest. `runs` (the whole plan, not
/// one shard's part) is recorded as `runs: {run_id: {variant, swept, legacy_run_id}}`, so a
/// report labels a record by this experiment's variant even when the record was made by
/// another experiment under another label (run ids ignore labels), and a record made under the
/// run's legacy id ([`crate::plan::legacy_run_id`]) is known as the same run.
pub fn write_manifest(
    exp: &Experiment,
    runs: &[RunSpec],
    config_hash: &str,
    commit: &str,
    versions: &BTreeMap<String, String>,
) -> Result<(), ExperimentError> {
    let envs: Vec<_> = exp
        .envs
        .iter()
        .map(|e| json!({"id": e.id, "dataset": e.dataset, "model": checkout_path(&e.model), "model_hash": e.model_hash}))
        .collect();
    let decoders: Vec<_> = exp
        .decoders
        .iter()
        .zip(&exp.variants)
        .map(|(d, vs)| {
            json!({
                "name": d.name, "kind": d.kind, "params": d.params,
                "variants": vs.iter().map(|v| json!({"label": v.label, "params": v.params})).collect::<Vec<_>>(),
            })
        })
        .collect();
    let labels: BTreeMap<&str, serde_json::Value> = runs
        .iter()
        .map(|r| {
            (
                r.run_id.as_str(),
                json!({"variant": r.variant, "swept": r.swept, "legacy_run_id": r.legacy_run_id}),
            )
        })
        .collect();
    let manifest = json!({
        "experiment": exp.name,
        "config_file": checkout_path(&exp.file),
        "config_hash": config_hash,
        "commit": commit,
        "versions": versions,
        "episode_length": exp.episode_length,
        "runtime": exp.runtime,
        "seeds": exp.seeds,
        "envs": envs,
        "decoders": decoders,
        "runs": labels,
        "report": {
            "baseline": exp.report.baseline,
            "bootstrap_samples": exp.report.bootstrap_samples,
            "confidence": exp.report.confidence,
            "seed": exp.report.seed,
        },
    });
    write_atomic(
        &exp.output.join("manifest.json"),
        &serde_json::to_string_pretty(&manifest).unwrap_or_default(),
    )
}

/// The legacy ids of the runs planned in `<dir>/manifest.json`, each mapped to the run's id
/// (empty without a manifest, or for one written before legacy ids were recorded).
pub fn legacy_ids(dir: &Path) -> Result<BTreeMap<String, String>, ExperimentError> {
    let path = dir.join("manifest.json");
    if !path.is_file() {
        return Ok(BTreeMap::new());
    }
    let bad = |reason: String| ExperimentError::Manifest {
        path: path.clone(),
        reason,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| bad(e.to_string()))?;
    let manifest: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    Ok(legacy_map(&manifest))
}

/// The `legacy_run_id -> run_id` pairs of a parsed manifest's `runs`.
pub(crate) fn legacy_map(manifest: &serde_json::Value) -> BTreeMap<String, String> {
    manifest["runs"]
        .as_object()
        .into_iter()
        .flatten()
        .filter_map(|(id, planned)| {
            let legacy = planned["legacy_run_id"].as_str()?;
            (legacy != id).then(|| (legacy.to_string(), id.clone()))
        })
        .collect()
}

/// Writes `text` to `path` atomically and durably: into a uniquely named temporary file in the
/// same directory (so threads and processes writing the same path never share one), synced,
/// renamed over `path`, then the directory synced so the rename itself survives a crash.
/// Readers see the old file or the new one, never a mix.
pub fn write_atomic(path: &Path, text: &str) -> Result<(), ExperimentError> {
    let err = |source| ExperimentError::Write {
        path: path.to_path_buf(),
        source,
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).map_err(err)?;
    let name = path.file_name().map_or("".into(), |n| n.to_string_lossy());
    let prefix = format!(".{name}.");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    // The mode `std::fs::write` gives (0666 less the umask), not tempfile's private 0600:
    // results are read by other users and jobs.
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    let mut tmp = builder.tempfile_in(dir).map_err(err)?;
    tmp.write_all(text.as_bytes()).map_err(err)?;
    tmp.as_file().sync_all().map_err(err)?;
    tmp.persist(path).map_err(|e| err(e.error))?;
    sync_dir(dir).map_err(err)
}
