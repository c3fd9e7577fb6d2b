//! `pbs verify`: replay every record's actions in Gymnasium itself (`models/replay/verify.py`),
//! not in this crate's environments, and check per-step rewards, returns, lengths and endings
//! bit for bit.

use std::path::PathBuf;

/// Arguments of `pbs verify`.
#[derive(Debug, clap::Args)]
pub struct VerifyArgs {
    /// Results directories (each with `records/*.jsonl`).
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// The Python with Gymnasium (default: `PBS_PYTHON`, else the checkout's `.venv`).
    #[arg(long)]
    python: Option<PathBuf>,
}

/// Runs the replay; fails when a record mismatches (each is listed) or the replay cannot run.
pub fn run(args: VerifyArgs) -> anyhow::Result<()> {
    super::python::run_module(args.python, "replay.verify", &args.dirs)
}
