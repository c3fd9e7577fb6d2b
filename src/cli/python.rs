//! Running one of the project's Python modules (`models/`) with the Python that has Gymnasium:
//! `pbs verify` and `pbs render` replay episodes in Gymnasium itself, not in this crate.

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context};

/// The checkout this binary's framework was built from (where `models/` lives).
fn checkout() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `python -m module args...` with `models/` on the path; `python` defaults to
/// `PBS_PYTHON`, else the checkout's `.venv` (which `scripts/setup.sh` makes). `Err` when it
/// cannot start or exits with a failure.
pub fn run_module<I, S>(python: Option<PathBuf>, module: &str, args: I) -> anyhow::Result<()>
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let python = python
        .or_else(|| std::env::var_os("PBS_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| checkout().join(".venv/bin/python"));
    let models = checkout().join("models");
    let file = models.join(module.replace('.', "/")).with_extension("py");
    if !file.is_file() {
        bail!(
            "{}: missing (a checkout of this project is needed)",
            file.display()
        );
    }
    let status = Command::new(&python)
        .arg("-m")
        .arg(module)
        .args(args)
        .env("PYTHONPATH", &models)
        .status()
        .with_context(|| format!("starting {} (set --python or PBS_PYTHON)", python.display()))?;
    if !status.success() {
        bail!("{module} failed ({status})");
    }
    Ok(())
}
