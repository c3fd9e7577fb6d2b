//! `pbs run` and `pbs dry-run`: play an experiment's episodes (resuming), or list them.

use std::path::PathBuf;

use anyhow::Context;
use decoders::Registry;
use experiments::{Progress, RunOptions};

use super::selection::SelectionArgs;
use crate::runner::TaskRunner;

/// Arguments of `pbs run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Experiment file (TOML, see docs/config-reference.md).
    config: PathBuf,
    #[command(flatten)]
    select: SelectionArgs,
    /// Episodes at once (overrides the config's `threads`).
    #[arg(long)]
    threads: Option<std::num::NonZeroUsize>,
    /// Model threads per episode: ONNX Runtime's intra-op threads, or the native runtime's
    /// (default: the cores divided among the episodes at once). Recorded in every record.
    #[arg(long)]
    intra_threads: Option<std::num::NonZeroUsize>,
    /// Start no episode once this long has passed (e.g. `2h30m`, `90m`); running episodes
    /// finish and are recorded, the rest stay pending for the next `pbs run`. For a batch
    /// job's or a session's wall-clock limit: set it to the limit less the longest episode.
    #[arg(long, value_name = "DURATION", value_parser = humantime::parse_duration)]
    stop_starting_after: Option<std::time::Duration>,
}

/// Arguments of `pbs dry-run`.
#[derive(Debug, clap::Args)]
pub struct DryRunArgs {
    /// Experiment file.
    config: PathBuf,
    #[command(flatten)]
    select: SelectionArgs,
}

/// Validates the config, then runs every unfinished episode and prints what was done.
pub fn run(args: RunArgs, registry: &Registry) -> anyhow::Result<()> {
    let exp = super::load::experiment(&args.config, registry)?;
    let threads = args.threads.map_or(exp.threads, usize::from);
    let assets = locomotion::assets_dir_from_env()?;
    let runner = TaskRunner::new(
        registry,
        assets,
        exp.runtime,
        args.intra_threads
            .map_or_else(|| intra_threads(threads), usize::from),
    );
    let summary = experiments::run(
        &exp,
        &runner,
        &RunOptions {
            shard: args.select.shard,
            threads: Some(threads),
            progress: Progress::Auto,
            datasets: args.select.datasets,
            decoders: args.select.decoders,
            max_seeds: args.select.max_seeds,
            stop_starting_after: args.stop_starting_after,
        },
    )
    .with_context(|| format!("running {}", args.config.display()))?;
    println!(
        "{}: {} runs, {} already done, {} completed now; results in {}",
        exp.name,
        summary.total,
        summary.skipped,
        summary.completed,
        exp.output.display()
    );
    if summary.not_started > 0 {
        println!(
            "{} runs not started (--stop-starting-after passed); run the same command again to continue",
            summary.not_started
        );
    }
    Ok(())
}

/// Model threads per episode: the cores divided among the episodes running at once.
fn intra_threads(episodes: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    (cores / episodes).max(1)
}

/// Validates the config and prints the runs it expands to.
pub fn dry_run(args: DryRunArgs, registry: &Registry) -> anyhow::Result<()> {
    let exp = super::load::experiment(&args.config, registry)?;
    print!(
        "{}",
        experiments::runner::dry_run_selected(&exp, args.select.shard, &args.select.selection())?
    );
    Ok(())
}
