//! `pbs merge`: combine shard result directories into one.

use std::path::PathBuf;

/// Arguments of `pbs merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Results directory to merge into (created if missing).
    output: PathBuf,
    /// Result directories to merge.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
}

/// Merges, keeping one record per run id, and prints the counts.
pub fn run(args: MergeArgs) -> anyhow::Result<()> {
    let s = experiments::merge::merge(&args.inputs, &args.output)?;
    println!(
        "{}: {} runs ({} added, {} duplicates skipped)",
        args.output.display(),
        s.records,
        s.added,
        s.duplicates
    );
    Ok(())
}
