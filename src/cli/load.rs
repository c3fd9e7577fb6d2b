//! Loading an experiment file with the real validators, shared by the subcommands that read one.

use std::path::Path;

use experiments::{Experiment, Validators};

use crate::runner::{ModelChecker, RegistryValidator};

/// Loads and validates `config` (decoder params by the registry, models against their envs).
/// Config errors print as `file:line:col: message`.
pub fn experiment(config: &Path) -> anyhow::Result<Experiment> {
    let exp = experiments::load(
        config,
        Validators {
            decoders: &RegistryValidator,
            models: &ModelChecker,
        },
    )?;
    Ok(exp)
}
