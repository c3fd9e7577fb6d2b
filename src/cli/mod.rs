//! Subcommands of `pbs`, one file each.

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
    /// Solve the paper's three-candidate portfolio example with every QP backend.
    Toy(toy::ToyArgs),
}

/// Runs the chosen subcommand.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Toy(args) => toy::run(args),
    }
}
