//! Merging the result directories of shards (run on different machines) into one.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{ExperimentError, StoreError};
use crate::manifest::{legacy_ids, write_atomic};
use crate::record::EpisodeRecord;
use crate::store::{add_as, read_all, StoredRecord, MAX_RECORDS_FILE_BYTES, RECORDS_DIR};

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
/// The new records go into files under [`MAX_RECORDS_FILE_BYTES`] each, as a run writes them.
pub fn merge(inputs: &[PathBuf], output: &Path) -> Result<MergeSummary, ExperimentError> {
    merge_with_limit(inputs, output, MAX_RECORDS_FILE_BYTES)
}

/// [`merge`] with the new records' files kept under `limit` bytes: the first is
/// `merged-{pid}-{n}.jsonl` (`n` the records the output held before), the next
/// `merged-{pid}-{n}-part2.jsonl`, and so on. A record larger than `limit` gets a file of its own.
pub fn merge_with_limit(
    inputs: &[PathBuf],
    output: &Path,
    limit: u64,
) -> Result<MergeSummary, ExperimentError> {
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
    let mut lines = Vec::with_capacity(new.len());
    for s in &new {
        let line = serde_json::to_string(&s.record).map_err(|e| StoreError::Serialise {
            run_id: s.record.run_id.clone(),
            reason: e.to_string(),
        })?;
        lines.push(line);
    }
    let stem = format!("merged-{}-{}", std::process::id(), existing);
    for (i, text) in texts_under(&lines, limit).iter().enumerate() {
        let name = match i {
            0 => format!("{stem}.jsonl"),
            _ => format!("{stem}-part{}.jsonl", i + 1),
        };
        write_atomic(&output.join(RECORDS_DIR).join(name), text)?;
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

/// Groups `lines` in order into JSON Lines texts of at most `limit` bytes each (newlines
/// included); a line longer than `limit` makes a text of its own.
fn texts_under(lines: &[String], limit: u64) -> Vec<String> {
    let mut texts: Vec<String> = Vec::new();
    let mut current = String::new();
    for line in lines {
        if !current.is_empty() && (current.len() + line.len() + 1) as u64 > limit {
            texts.push(std::mem::take(&mut current));
        }
        current.push_str(line);
        current.push('\n');
    }
    if !current.is_empty() {
        texts.push(current);
    }
    texts
}

#[cfg(test)]
mod tests {
    use super::texts_under;

    fn lines(lens: &[usize]) -> Vec<String> {
        lens.iter().map(|&n| "x".repeat(n)).collect()
    }

    #[test]
    fn texts_stay_under_the_limit_and_keep_every_line_in_order() {
        let ls = lines(&[3, 3, 3, 1, 7]);
        let texts = texts_under(&ls, 8);
        assert_eq!(texts, ["xxx\nxxx\n", "xxx\nx\n", "xxxxxxx\n"]);
        assert_eq!(
            texts.concat(),
            ls.iter().map(|l| format!("{l}\n")).collect::<String>()
        );
    }

    #[test]
    fn a_line_longer_than_the_limit_stands_alone() {
        assert_eq!(
            texts_under(&lines(&[2, 9, 2]), 4),
            ["xx\n", "xxxxxxxxx\n", "xx\n"]
        );
        assert!(texts_under(&[], 4).is_empty());
    }
}
