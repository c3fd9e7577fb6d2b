//! Typed errors: every failure names what went wrong and where, before or during a run.

use std::path::PathBuf;

/// A config problem, found before any episode starts.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read at all.
    #[error("cannot read config {path}: {source}")]
    Read {
        /// The config file.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// A syntax, type, range or consistency error at a place in the file.
    #[error("{file}:{line}:{column}: {message}")]
    At {
        /// The config file.
        file: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What is wrong, and the allowed values where there is a closed set.
        message: String,
    },
}

/// A problem with the result store (reading or appending records).
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// Opening, writing or syncing a records file failed.
    #[error("result store {path}: {source}")]
    Io {
        /// The file or directory involved.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// A complete (newline-terminated) line is not a valid record: not a torn write, so the
    /// store is damaged and nothing is guessed.
    #[error("{path}:{line}: not a valid episode record: {reason}")]
    Corrupt {
        /// The records file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// The JSON error.
        reason: String,
    },
    /// Two records for one run id disagree beyond timings: results from different code or
    /// configs were mixed into one directory.
    #[error("run {run_id} has conflicting records in {first} and {second}")]
    Conflict {
        /// The run id.
        run_id: String,
        /// File of the first record.
        first: PathBuf,
        /// File of the second record.
        second: PathBuf,
    },
    /// A directory given as results has neither `records/` nor `manifest.json`.
    #[error("{path}: not a results directory (it has neither records/ nor manifest.json)")]
    NotResults {
        /// The directory.
        path: PathBuf,
    },
    /// A record could not be serialised.
    #[error("cannot serialise record {run_id}: {reason}")]
    Serialise {
        /// The run id.
        run_id: String,
        /// The serde error.
        reason: String,
    },
}

/// Why an episode could not be run; returned by an [`crate::EpisodeRunner`].
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub struct RunError {
    /// Human-readable cause (env, model or decoder failure).
    pub message: String,
}

impl RunError {
    /// Wraps any displayable cause.
    pub fn new(message: impl Into<String>) -> Self {
        RunError {
            message: message.into(),
        }
    }
}

/// A failure of a whole `run` invocation.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// The config is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The result store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Some episodes failed; the finished ones are stored and a rerun retries the rest.
    #[error("{failed} of {attempted} episodes failed; first: run {first_run_id}: {first_error}")]
    Episodes {
        /// How many failed.
        failed: usize,
        /// How many were attempted in this invocation.
        attempted: usize,
        /// Run id of the first failure.
        first_run_id: String,
        /// Its error.
        first_error: String,
    },
    /// `--shard` was not `i/n` with `0 <= i < n`.
    #[error("invalid shard {given:?}: {reason} (expected i/n with 0 <= i < n, e.g. 0/4)")]
    Shard {
        /// The text given.
        given: String,
        /// What is wrong.
        reason: String,
    },
    /// `--dataset` named a row the experiment does not have.
    #[error("{config}: no [[env]] has dataset {given:?}; its datasets: {known}")]
    UnknownDataset {
        /// The experiment file.
        config: PathBuf,
        /// The label given.
        given: String,
        /// The experiment's dataset labels, comma-separated.
        known: String,
    },
    /// `--decoder` named an entry the experiment does not have.
    #[error("{config}: no [[decoder]] is named {given:?}; its decoders: {known}")]
    UnknownDecoder {
        /// The experiment file.
        config: PathBuf,
        /// The name given.
        given: String,
        /// The experiment's decoder names, comma-separated.
        known: String,
    },
    /// Writing an output file (manifest, report, script) failed.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// Another process is already running this shard into this output directory.
    #[error(
        "another `run` already holds {lock} (shard {shard} of {output}); wait for it or stop it \
         — two processes would play the same episodes twice (other shards or `--dataset` rows \
         can run beside it)"
    )]
    Busy {
        /// The output directory.
        output: PathBuf,
        /// The shard.
        shard: String,
        /// The lock file.
        lock: PathBuf,
    },
    /// A report could not be made from the records.
    #[error("report: {0}")]
    Report(String),
    /// A results directory's `manifest.json` could not be read.
    #[error("{path}: {reason}")]
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}
