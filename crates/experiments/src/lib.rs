//! Experiments: TOML configs with sweeps, expansion into runs with stable ids, a parallel
//! resumable runner with durable JSON Lines records, deterministic sharding, Slurm job-array
//! scripts, merging of shard results, and reports (Table-1 style tables, significance tests,
//! plots).
//!
//! Episode execution sits behind [`EpisodeRunner`]; decoder and model checks behind
//! [`DecoderValidator`] and [`EnvModelChecker`]. The binary implements them over the env,
//! model and decoder crates.

pub mod config;
pub mod episode;
pub mod error;
pub mod location;
pub mod manifest;
pub mod merge;
pub mod plan;
pub mod provenance;
pub mod record;
pub mod report;
pub mod runner;
mod schema;
pub mod shard;
pub mod slurm;
pub mod stats;
pub mod store;
pub mod sweep;
pub mod testing;
pub mod validate;

pub use config::{load, parse, Experiment};
pub use episode::{
    Diagnostics, EpisodeObserver, EpisodeResult, EpisodeRunner, Outcome, StepReport,
};
pub use error::{ConfigError, ExperimentError, RunError, StoreError};
pub use plan::{expand, RunSpec};
pub use record::EpisodeRecord;
pub use runner::{dry_run, run, Progress, RunOptions, RunSummary};
pub use schema::SCHEMA_KEYS;
pub use shard::Shard;
pub use validate::{DecoderValidator, EnvModelChecker, ModelInfo, ParamError, Validators};
