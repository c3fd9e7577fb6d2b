//! The `pbs` command line, one file per subcommand. Every subcommand runs with the
//! [`Registry`] handed to [`main`]: the built-ins for the `pbs` binary, a user's own decoders
//! and backends as well for a binary of theirs.

use std::ffi::OsString;
use std::io::IsTerminal;

use decoders::Registry;

mod estimate;
mod load;
mod merge;
mod python;
mod render;
mod report;
mod run;
mod selection;
mod slurm;
mod toy;
mod verify;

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
    /// Estimate the core-hours an experiment's pending runs take, from its finished episodes.
    Estimate(estimate::EstimateArgs),
    /// Write Table 1, significance tests and plots from a results directory.
    Report(report::ReportArgs),
    /// Write a Slurm job-array script that runs an experiment in shards.
    Slurm(slurm::SlurmArgs),
    /// Merge result directories (e.g. of shards) into one.
    Merge(merge::MergeArgs),
    /// Solve the paper's three-candidate portfolio example with every QP backend.
    Toy(toy::ToyArgs),
    /// Replay every record's actions in Gymnasium and check returns and lengths bit for bit.
    Verify(verify::VerifyArgs),
    /// Render a recorded episode as an animated GIF (MuJoCo's offscreen renderer).
    Render(render::RenderArgs),
}

/// The whole command line: logs to stderr (`RUST_LOG`, default `warn`), parses the process's
/// arguments and runs the subcommand with `registry`; errors print as `error: ...` with their
/// causes, and give a failure exit code.
pub fn main(registry: Registry) -> std::process::ExitCode {
    crate::memory::keep_freed_memory();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        // Colour only on a terminal: a log redirected to a file stays plain text to parse
        // (e.g. `python -m data.portfolio_log` on a `RUST_LOG=decoders::pbs=debug` log).
        .with_ansi(std::io::stderr().is_terminal())
        .init();
    let args = Cli::parse_from(std::env::args_os());
    match run(args, &registry) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Parses `args` (the program name first, as `pbs dry-run FILE`) and runs the subcommand with
/// `registry`, without touching logging or the exit code.
pub fn run_args<I, T>(registry: &Registry, args: I) -> anyhow::Result<()>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    run(Cli::try_parse_from(args)?, registry)
}

/// Runs the chosen subcommand with `registry`.
pub fn run(cli: Cli, registry: &Registry) -> anyhow::Result<()> {
    match cli.command {
        Command::Run(args) => run::run(args, registry),
        Command::DryRun(args) => run::dry_run(args, registry),
        Command::Estimate(args) => estimate::run(args, registry),
        Command::Report(args) => report::run(args),
        Command::Slurm(args) => slurm::run(args, registry),
        Command::Merge(args) => merge::run(args),
        Command::Toy(args) => toy::run(args, registry),
        Command::Verify(args) => verify::run(args),
        Command::Render(args) => render::run(args),
    }
}
