//! `pbs estimate`: the core-hours an experiment's pending runs are expected to take.

use std::path::PathBuf;

use decoders::Registry;
use experiments::runner::Selection;
use experiments::Shard;

/// Arguments of `pbs estimate`.
#[derive(Debug, clap::Args)]
pub struct EstimateArgs {
    /// Experiment file.
    config: PathBuf,
    /// Only shard `i` of `n`.
    #[arg(long)]
    shard: Option<Shard>,
    /// Only this dataset row (repeatable).
    #[arg(long = "dataset", value_name = "LABEL")]
    datasets: Vec<String>,
    /// Only this decoder entry (repeatable).
    #[arg(long = "decoder", value_name = "NAME")]
    decoders: Vec<String>,
    /// Only each decoder entry's first N seeds.
    #[arg(long, value_name = "N")]
    max_seeds: Option<usize>,
    /// A results directory of short runs of the same cells (e.g. 20 steps each): prices the
    /// cells that have no finished episode yet, at its step times x the full episode length.
    #[arg(long, value_name = "DIR")]
    step_times: Option<PathBuf>,
}

/// Validates the config and prints each cell's pending runs and their expected core-hours.
pub fn run(args: EstimateArgs, registry: &Registry) -> anyhow::Result<()> {
    let exp = super::load::experiment(&args.config, registry)?;
    let estimate = experiments::estimate::estimate(
        &exp,
        args.shard,
        &Selection {
            datasets: &args.datasets,
            decoders: &args.decoders,
            max_seeds: args.max_seeds,
        },
        args.step_times.as_deref(),
    )?;
    print!("{}", estimate.render());
    Ok(())
}
