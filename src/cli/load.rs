//! Loading an experiment file with the real validators, shared by the subcommands that read one.

use std::path::Path;

use decoders::Registry;
use experiments::{Experiment, Validators};

use crate::runner::{ModelChecker, RegistryValidator};

/// Loads and validates `config` (decoder kinds and params by `registry`, models against their
/// envs). Config errors print as `file:line:col: message`.
pub fn experiment(config: &Path, registry: &Registry) -> anyhow::Result<Experiment> {
    if !config.is_file() {
        anyhow::bail!("{}: no such experiment file", config.display());
    }
    // Models are loaded while the config is checked; say what is missing before that.
    runtime_var("ORT_DYLIB_PATH")?;
    let exp = experiments::load(
        config,
        Validators {
            decoders: &RegistryValidator(registry),
            models: &ModelChecker,
        },
    )?;
    Ok(exp)
}

/// The value of a variable the runtime needs (`.cargo/config.toml`, written by
/// `scripts/setup.sh`, sets them for `cargo run`; a bare `pbs` needs them exported).
pub fn runtime_var(name: &str) -> anyhow::Result<String> {
    match std::env::var(name) {
        Ok(v) if !v.is_empty() => Ok(v),
        _ => anyhow::bail!(
            "{name} is not set: run through `cargo run --release -- ...` (which takes it from \
             .cargo/config.toml, written by scripts/setup.sh) or export it as set there"
        ),
    }
}
