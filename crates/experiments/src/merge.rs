//! Merging the result directories of shards (run on different machines) into one.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{ExperimentError, StoreError};
use crate::manifest::{legacy_ids, write_atomic};
use crate::record::EpisodeRecord;
use crate::store::{add_as, read_all, StoredRecord, RECORDS_DIR};

/// What a merge did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MergeSummary {
    /// Distinct runs in the output after the merge.
    pub records: usize,
    /// Records newly written to the output.
    pub added: usize,
    /// Records seen more than once (identical apart from timings) and kept once.
    pub duplicates: usize,
}

/// Merges the records of `inputs` (result directories) into `output`, keeping one record per
/// run id and failing on conflicting duplicates. A record stored under a run's legacy id (one
/// made before ids hashed resolved params) is the same run as one under its id, as any of the
/// directories' manifests pairs them. Idempotent: merging again adds nothing. The
/// first input's `manifest.json` is copied when `output` has none. An input with a manifest
/// and no `records/` (a shard that held no runs) adds nothing; one with neither is an error.
pub fn merge(inputs: &[PathBuf], output: &Path) -> Result<MergeSummary, ExperimentError> {
    let mut aliases = legacy_ids(output)?;
    for dir in inputs {
        aliases.extend(legacy_ids(dir)?);
    }
    let id_of = |r: &EpisodeRecord| aliases.get(&r.run_id).unwrap_or(&r.run_id).clone();
    let mut all: BTreeMap<String, StoredRecord> = BTreeMap::new();
    for (_, stored) in read_all(output)? {
        add_as(&mut all, id_of(&stored.record), stored.record, &stored.file)?;
    }
    let existing = all.len();
    let mut seen = 0usize;
    for dir in inputs {
        if !dir.join(RECORDS_DIR).is_dir() {
            // A shard that held no runs writes its manifest and no records: nothing to add.
            if dir.join("manifest.json").is_file() {
                continue;
            }
            return Err(StoreError::NotResults { path: dir.clone() }.into());
        }
        for (_, stored) in read_all(dir)? {
            seen += 1;
            add_as(&mut all, id_of(&stored.record), stored.record, &stored.file)?;
        }
    }
    let new: Vec<&StoredRecord> = all
        .values()
        .filter(|s| !s.file.starts_with(output))
        .collect();
    if !new.is_empty() {
        let mut text = String::new();
        for s in &new {
            let line = serde_json::to_string(&s.record).map_err(|e| StoreError::Serialise {
                run_id: s.record.run_id.clone(),
                reason: e.to_string(),
            })?;
            text.push_str(&line);
            text.push('\n');
        }
        let name = format!("merged-{}-{}.jsonl", std::process::id(), existing);
        write_atomic(&output.join(RECORDS_DIR).join(name), &text)?;
    }
    let manifest = output.join("manifest.json");
    if !manifest.exists() {
        if let Some(src) = inputs
            .iter()
            .map(|d| d.join("manifest.json"))
            .find(|p| p.exists())
        {
            let text = std::fs::read_to_string(&src).map_err(|source| ExperimentError::Write {
                path: src.clone(),
                source,
            })?;
            write_atomic(&manifest, &text)?;
        }
    }
    Ok(MergeSummary {
        records: all.len(),
        added: new.len(),
        duplicates: seen + existing - all.len(),
    })
}
