//! `pbs slurm`: a Slurm job-array script whose task `i` runs shard `i/n` of an experiment.

use std::path::PathBuf;

use anyhow::Context;
use decoders::Registry;
use experiments::slurm::{write_slurm_script, SlurmOptions};

/// Arguments of `pbs slurm`.
#[derive(Debug, clap::Args)]
pub struct SlurmArgs {
    /// Experiment file.
    config: PathBuf,
    /// Number of shards (array tasks).
    #[arg(long)]
    shards: std::num::NonZeroU64,
    /// Where to write the script.
    #[arg(long)]
    script: PathBuf,
    /// Slurm partition.
    #[arg(long)]
    partition: Option<String>,
    /// Time limit per task (Slurm syntax, e.g. `02:00:00`).
    #[arg(long)]
    time: Option<String>,
    /// At most this many tasks at once.
    #[arg(long)]
    max_parallel: Option<u64>,
    /// Passed to every task's `pbs run` (e.g. `3h30m` under a `--time` of four hours): a task
    /// starts no episode past it, so the time limit cuts no episode off.
    #[arg(long, value_name = "DURATION", value_parser = parse_duration_word)]
    stop_starting_after: Option<String>,
}

/// Checks a duration the way `pbs run` will parse it, keeping the text for the script.
fn parse_duration_word(s: &str) -> Result<String, humantime::DurationError> {
    humantime::parse_duration(s).map(|_| s.to_string())
}

/// Validates the config (so a bad one fails here, not in every array task) and writes the script.
pub fn run(args: SlurmArgs, registry: &Registry) -> anyhow::Result<()> {
    let exp = super::load::experiment(&args.config, registry)?;
    let pbs = std::env::current_exe().context("locating the pbs binary")?;
    let config = std::path::absolute(&args.config)
        .with_context(|| format!("resolving {}", args.config.display()))?;
    // The tasks get the runtime's locations explicitly, whatever environment sbatch passes on.
    let mut command = vec!["env".to_string()];
    for var in ["ORT_DYLIB_PATH", locomotion::ASSETS_ENV_VAR] {
        command.push(format!("{var}={}", super::load::runtime_var(var)?));
    }
    command.extend([
        pbs.display().to_string(),
        "run".into(),
        config.display().to_string(),
    ]);
    if let Some(limit) = args.stop_starting_after {
        command.extend(["--stop-starting-after".into(), limit]);
    }
    let mut options = SlurmOptions::for_experiment(&exp, args.shards.get(), command);
    options.partition = args.partition;
    options.time = args.time;
    options.max_parallel = args.max_parallel;
    write_slurm_script(&options, &args.script)?;
    println!(
        "wrote {} ({} array tasks; logs in {}); submit with: sbatch {}",
        args.script.display(),
        args.shards,
        options.log_dir.display(),
        args.script.display()
    );
    Ok(())
}
