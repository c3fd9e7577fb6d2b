//! `pbs verify`: replay every record's actions in Gymnasium itself (the project's Python,
//! `models/replay/verify.py`), not in this crate's environments, and check returns, per-step
//! rewards, lengths and endings bit for bit.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context};

/// Arguments of `pbs verify`.
#[derive(Debug, clap::Args)]
pub struct VerifyArgs {
    /// Results directories (each with `records/*.jsonl`).
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// The Python with Gymnasium (default: `PBS_PYTHON`, else the checkout's `.venv`, which
    /// `scripts/setup.sh` makes).
    #[arg(long)]
    python: Option<PathBuf>,
}

/// The checkout this binary's framework was built from (where `models/` lives).
fn checkout() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Runs the replay; fails when a record mismatches or the replay cannot run.
pub fn run(args: VerifyArgs) -> anyhow::Result<()> {
    let python = args
        .python
        .or_else(|| std::env::var_os("PBS_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| checkout().join(".venv/bin/python"));
    let models = checkout().join("models");
    if !models.join("replay/verify.py").is_file() {
        bail!(
            "{}: no replay/verify.py (a checkout of this project is needed)",
            models.display()
        );
    }
    let status = Command::new(&python)
        .args(["-m", "replay.verify"])
        .args(&args.dirs)
        .env("PYTHONPATH", &models)
        .status()
        .with_context(|| format!("starting {} (set --python or PBS_PYTHON)", python.display()))?;
    if !status.success() {
        bail!(
            "verify: some records did not replay as recorded (listed above), or the replay failed"
        );
    }
    Ok(())
}
