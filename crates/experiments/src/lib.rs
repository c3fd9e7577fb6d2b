//! Experiments: TOML configs with sweeps, expansion into runs with stable ids, a parallel
//! resumable runner with durable JSON Lines records, deterministic sharding, Slurm job-array
//! scripts, merging of shard results, and reports (Table-1 style tables, significance tests,
//! plots).
//!
//! Episode execution sits behind [`EpisodeRunner`]; decoder and model checks behind
//! [`DecoderValidator`] and [`EnvModelChecker`]. The binary implements them over the env,
//! model and decoder crates.
//!
//! # Calls a command line makes
//! - `load(path, Validators { decoders, models })` -> [`Experiment`] (all config errors here)
//! - `dry_run(&exp, shard, datasets)` -> the listing; `run(&exp, &runner, &RunOptions)` -> [`RunSummary`]
//! - [`slurm::write_slurm_script`] with [`slurm::SlurmOptions::for_experiment`]
//! - [`merge::merge`]`(inputs, output)`; [`report::write_report`]`(results, out, &options)`
//!   with [`report::ReportOptions::from_manifest`]
//!
//! # The episode seam
//! A real runner plays `spec` (env id, model directory, decoder kind and resolved params,
//! seed, episode length) and reports each step to the observer with its time split by
//! component; it must be deterministic in `spec.seed`, and may be called from several threads
//! at once (share loaded models, build env and decoder per episode):
//!
//! ```text
//! fn run_episode(&self, spec, observer) -> Result<EpisodeResult, RunError> {
//!     env = make_env(&spec.env); obs = env.reset(spec.seed)
//!     model = self.models[&spec.model]; decoder = registry(spec.decoder_kind, spec.params)
//!     rng = ChaCha8Rng::seed_from_u64(spec.seed)
//!     for t in 0..spec.episode_length {
//!         plan = planner.act(obs, model, decoder, rng)            // time: model, solver
//!         (obs, r, terminated, truncated) = env.step(plan.action) // time: env
//!         observer.on_step(&StepReport { reward: r, components: &[("model", ..), ("solver", ..), ("env", ..)] })
//!         if terminated { break }
//!     }
//!     Ok(EpisodeResult { raw_return, normalized_return: d4rl_normalized_score(..), length,
//!         outcome, diagnostics: mean effective beam width, solver failures, series })
//! }
//! ```

#![warn(missing_docs)]

mod checks;
pub mod config;
pub mod episode;
pub mod error;
pub mod estimate;
pub mod location;
pub mod manifest;
pub mod merge;
pub mod model_runtime;
pub mod overrides;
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
pub mod synthetic;
pub mod validate;

pub use config::{load, parse, Experiment};
pub use episode::{
    Diagnostics, EpisodeObserver, EpisodeResult, EpisodeRunner, Outcome, RecordedSolverEvent,
    Replay, StepReport,
};
pub use error::{ConfigError, ExperimentError, RunError, StoreError};
pub use model_runtime::ModelRuntime;
pub use plan::{expand, RunSpec};
pub use record::EpisodeRecord;
pub use runner::{dry_run, run, Progress, RunOptions, RunSummary};
pub use schema::SCHEMA_KEYS;
pub use shard::Shard;
pub use validate::{DecoderValidator, EnvModelChecker, ModelInfo, ParamError, Validators};
