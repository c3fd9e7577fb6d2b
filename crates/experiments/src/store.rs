//! The result store: JSON Lines under `<output>/records/`, files of their own per writing
//! process (a new one before a file passes [`MAX_RECORDS_FILE_BYTES`]), each record appended with one `write` and an `fsync` (`File::sync_all`) as its episode ends; the
//! directory is synced when a records file is created. A process killed mid-write leaves at most
//! one torn last line in its own file; readers drop it (with a warning) and the run reruns.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{ErrorKind, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use crate::error::StoreError;
use crate::record::EpisodeRecord;

/// Subdirectory of the output directory holding the records files.
pub const RECORDS_DIR: &str = "records";

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The size a records file stays under: a writer whose next record would take its file past it
/// begins a new file, so results directories stay committable (well below the 50 MB at which
/// common git hosts warn). A single record larger than this still gets a file of its own.
pub const MAX_RECORDS_FILE_BYTES: u64 = 16 * 1024 * 1024;

/// Appends records durably to files of its own, beginning a new file before one passes its
/// size limit ([`MAX_RECORDS_FILE_BYTES`] by default).
pub struct RecordWriter {
    /// `<output>/records`.
    dir: PathBuf,
    /// `{tag}-{pid}-{nanos}`: every file of this writer starts with it.
    stem: String,
    /// Files begun so far (the first has no part suffix).
    parts: u32,
    path: PathBuf,
    file: Option<File>,
    /// Every file created so far, in order.
    created: Vec<PathBuf>,
    /// Bytes in the current file.
    written: u64,
    limit: u64,
}

impl RecordWriter {
    /// A writer for `output`; `tag` (e.g. the shard) goes into the file name together with the
    /// process id and start time, so concurrent or successive processes never share a file.
    /// The file is created on the first record.
    pub fn new(output: &Path, tag: &str) -> Self {
        Self::with_limit(output, tag, MAX_RECORDS_FILE_BYTES)
    }

    /// [`RecordWriter::new`] with files kept under `limit` bytes: the second file of the
    /// writer is `{tag}-{pid}-{nanos}-part2.jsonl`, and so on.
    pub fn with_limit(output: &Path, tag: &str, limit: u64) -> Self {
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let stem = format!("{tag}-{}-{nanos}", std::process::id());
        let dir = output.join(RECORDS_DIR);
        RecordWriter {
            path: dir.join(format!("{stem}.jsonl")),
            dir,
            stem,
            parts: 1,
            file: None,
            created: Vec::new(),
            written: 0,
            limit,
        }
    }

    /// The file this writer appends to now (its last, when it has begun several).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Every file this writer has created, in order (none before its first record).
    pub fn files(&self) -> &[PathBuf] {
        &self.created
    }

    /// Writes one record as one line with a single write, then syncs it to disk.
    pub fn append(&mut self, record: &EpisodeRecord) -> Result<(), StoreError> {
        let mut line = serde_json::to_string(record).map_err(|e| StoreError::Serialise {
            run_id: record.run_id.clone(),
            reason: e.to_string(),
        })?;
        line.push('\n');
        if self.file.is_some() && self.written + line.len() as u64 > self.limit {
            self.parts += 1;
            self.path = self
                .dir
                .join(format!("{}-part{}.jsonl", self.stem, self.parts));
            self.file = None;
            self.written = 0;
        }
        if self.file.is_none() {
            std::fs::create_dir_all(&self.dir).map_err(io(&self.dir))?;
            let f = OpenOptions::new()
                .create(true)
                .append(true)
                .open(&self.path)
                .map_err(io(&self.path))?;
            // Make the new directory entry itself durable.
            sync_dir(&self.dir).map_err(io(&self.dir))?;
            self.file = Some(f);
            self.created.push(self.path.clone());
        }
        let f = self.file.as_mut().expect("opened above");
        f.write_all(line.as_bytes()).map_err(io(&self.path))?;
        // Data and metadata (the file's new length) reach the disk before the episode counts
        // as done.
        f.sync_all().map_err(io(&self.path))?;
        self.written += line.len() as u64;
        Ok(())
    }
}

/// Syncs directory `dir` itself, so entries created or renamed in it survive a crash.
/// A no-op where directories cannot be opened as files (not Unix) or a file system does not
/// sync directories (`EINVAL`).
pub(crate) fn sync_dir(dir: &Path) -> std::io::Result<()> {
    if !cfg!(unix) {
        return Ok(());
    }
    match File::open(dir).and_then(|d| d.sync_all()) {
        Err(e) if matches!(e.kind(), ErrorKind::InvalidInput | ErrorKind::Unsupported) => {
            tracing::debug!(dir = %dir.display(), error = %e, "directory sync not supported here");
            Ok(())
        }
        r => r,
    }
}

/// A record with the file it was read from.
#[derive(Debug, Clone)]
pub struct StoredRecord {
    /// The record.
    pub record: EpisodeRecord,
    /// Its records file.
    pub file: PathBuf,
}

/// Every records file under `output/records`, sorted by name.
pub fn record_files(output: &Path) -> Result<Vec<PathBuf>, StoreError> {
    let dir = output.join(RECORDS_DIR);
    if !dir.exists() {
        return Ok(Vec::new());
    }
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(io(&dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "jsonl"))
        .collect();
    files.sort();
    Ok(files)
}

/// Reads one records file. A final line without its newline is a torn write: dropped with a
/// warning. Any other bad line is corruption and an error.
pub fn read_file(path: &Path) -> Result<Vec<EpisodeRecord>, StoreError> {
    let text = std::fs::read(path).map_err(io(path))?;
    let text = String::from_utf8_lossy(&text);
    let mut out = Vec::new();
    let complete = text.ends_with('\n');
    let lines: Vec<&str> = text.split_terminator('\n').collect();
    for (i, line) in lines.iter().enumerate() {
        let last = i + 1 == lines.len();
        if line.trim().is_empty() {
            continue;
        }
        if last && !complete {
            tracing::warn!(
                file = %path.display(),
                line = i + 1,
                "dropping a torn last record (interrupted write); its run will be redone"
            );
            continue;
        }
        let record =
            serde_json::from_str::<EpisodeRecord>(line).map_err(|e| StoreError::Corrupt {
                path: path.to_path_buf(),
                line: i + 1,
                reason: e.to_string(),
            })?;
        out.push(record);
    }
    Ok(out)
}

/// All records in `output`, one per run id. Duplicates (the same run finished by two processes,
/// or shards merged twice) are kept once when they agree apart from timings and code
/// provenance; a disagreement is
/// a [`StoreError::Conflict`].
pub fn read_all(output: &Path) -> Result<BTreeMap<String, StoredRecord>, StoreError> {
    let mut by_id: BTreeMap<String, StoredRecord> = BTreeMap::new();
    for file in record_files(output)? {
        for record in read_file(&file)? {
            add(&mut by_id, record, &file)?;
        }
    }
    Ok(by_id)
}

pub(crate) fn add(
    by_id: &mut BTreeMap<String, StoredRecord>,
    record: EpisodeRecord,
    file: &Path,
) -> Result<(), StoreError> {
    add_as(by_id, record.run_id.clone(), record, file)
}

/// Adds `record` as run `id`: its own run id, or the run id its legacy id stands for. Records
/// of one run under its two ids store the params differently (as written, resolved), which the
/// id already fixes; they are compared without them.
pub(crate) fn add_as(
    by_id: &mut BTreeMap<String, StoredRecord>,
    id: String,
    record: EpisodeRecord,
    file: &Path,
) -> Result<(), StoreError> {
    match by_id.get(&id) {
        Some(prev) => {
            let comparable = |r: &EpisodeRecord| {
                let mut r = r.result_part();
                if prev.record.run_id != record.run_id {
                    r.run_id.clear();
                    r.params.clear();
                }
                r
            };
            if comparable(&prev.record) != comparable(&record) {
                return Err(StoreError::Conflict {
                    run_id: id,
                    first: prev.file.clone(),
                    second: file.to_path_buf(),
                });
            }
            tracing::debug!(run_id = %id, stored_as = %record.run_id, "duplicate record ignored");
        }
        None => {
            by_id.insert(
                id,
                StoredRecord {
                    record,
                    file: file.to_path_buf(),
                },
            );
        }
    }
    Ok(())
}
