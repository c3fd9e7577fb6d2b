//! `pbs estimate`: the core-hours an experiment's pending runs are expected to take.

use std::path::PathBuf;

use decoders::Registry;

use super::selection::SelectionArgs;

/// Arguments of `pbs estimate`.
#[derive(Debug, clap::Args)]
pub struct EstimateArgs {
    /// Experiment file.
    config: PathBuf,
    #[command(flatten)]
    select: SelectionArgs,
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
        args.select.shard,
        &args.select.selection(),
        args.step_times.as_deref(),
    )?;
    print!("{}", estimate.render());
    Ok(())
}
