//! Subcommands of `pbs`, one file each.

mod load;
mod merge;
mod report;
mod run;
mod slurm;
mod toy;

use clap::{Parser, Subcommand};

/// Transformer decoding for offline RL: Trajectory Transformer beam search and Portfolio Beam
/// Search.
#[derive(Debug, Parser)]
#[command(name = "pbs", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run an experiment's episodes (finished ones are skipped).
    Run(run::RunArgs),
    /// Validate an experiment and list its runs without running them.
    DryRun(run::DryRunArgs),
    /// Write Table 1, significance tests and plots from a results directory.
    Report(report::ReportArgs),
    /// Write a Slurm job-array script that runs an experiment in shards.
    Slurm(slurm::SlurmArgs),
    /// Merge result directories (e.g. of shards) into one.
    Merge(merge::MergeArgs),
    /// Solve the paper's three-candidate portfolio example with every QP backend.
    Toy(toy::ToyArgs),
}

/// Runs the chosen subcommand.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run(args) => run::run(args),
        Command::DryRun(args) => run::dry_run(args),
        Command::Report(args) => report::run(args),
        Command::Slurm(args) => slurm::run(args),
        Command::Merge(args) => merge::run(args),
        Command::Toy(args) => toy::run(args),
    }
}
