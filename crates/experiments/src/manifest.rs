//! `manifest.json`: the experiment as resolved, with code provenance, next to its records.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::json;

use crate::config::Experiment;
use crate::error::ExperimentError;
use crate::plan::RunSpec;

/// Writes `<output>/manifest.json` atomically (temp file + rename), so concurrent shards
/// sharing an output directory never leave a half-written manifest. `runs` (the whole plan, not
/// one shard's part) is recorded as `runs: {run_id: {variant, swept}}`, so a report labels a
/// record by this experiment's variant even when the record was made by another experiment
/// under another label (run ids ignore labels).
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
        .map(|e| json!({"id": e.id, "dataset": e.dataset, "model": e.model, "model_hash": e.model_hash}))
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
                json!({"variant": r.variant, "swept": r.swept}),
            )
        })
        .collect();
    let manifest = json!({
        "experiment": exp.name,
        "config_file": exp.file,
        "config_hash": config_hash,
        "commit": commit,
        "versions": versions,
        "episode_length": exp.episode_length,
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

/// Writes `text` to `path` through a uniquely named temporary file and a rename.
pub fn write_atomic(path: &Path, text: &str) -> Result<(), ExperimentError> {
    let err = |source| ExperimentError::Write {
        path: path.to_path_buf(),
        source,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(err)?;
    }
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    std::fs::write(&tmp, text).map_err(err)?;
    std::fs::rename(&tmp, path).map_err(err)
}
