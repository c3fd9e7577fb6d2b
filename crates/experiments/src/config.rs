//! Loading and validating an experiment config: every problem is reported with file, line and
//! column before any work starts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::checks::{
    check_name, decoders, envs, in_range, normalize, report, seeds, MAX_EPISODE_LENGTH, MAX_THREADS,
};
use crate::error::ConfigError;
use crate::location::{line_column, SpanIndex};
use crate::model_runtime::ModelRuntime;
use crate::overrides::env_overrides;
use crate::schema::RawConfig;
use crate::sweep::{decoder_variants, parse_sweeps, Sweep, Variant};
use crate::validate::{ParamError, Validators};

/// One environment with its model, as validated.
#[derive(Debug, Clone)]
pub struct EnvEntry {
    /// Environment id, e.g. `HalfCheetah-v5`.
    pub id: String,
    /// Row label in tables (e.g. `halfcheetah-medium`); defaults to the model directory name.
    pub dataset: String,
    /// Model directory, resolved against the config file's directory.
    pub model: PathBuf,
    /// Content hash reported by the model checker.
    pub model_hash: String,
    /// Per-decoder parameter overrides for this environment (`[env.params]`): decoder entry
    /// name -> table laid over that entry's params (after sweeps) by
    /// [`crate::overrides::overlay`].
    pub params: BTreeMap<String, toml::Table>,
}

impl EnvEntry {
    /// The params a run of `decoder` with variant params `params` uses in this environment.
    pub fn resolve(&self, decoder: &str, params: &toml::Table) -> toml::Table {
        match self.params.get(decoder) {
            Some(over) => crate::overrides::overlay(params, over),
            None => params.clone(),
        }
    }
}

/// One decoder entry as written (before sweeps).
#[derive(Debug, Clone)]
pub struct DecoderEntry {
    /// Unique entry name; sweeps address it as `NAME.param`.
    pub name: String,
    /// Registered decoder kind, e.g. `beam` or `pbs`.
    pub kind: String,
    /// Its parameters, validated by the decoders' registry after sweeps are applied.
    pub params: toml::Table,
    /// The seeds of this entry's runs, where it has its own (`decoder.seeds`); `None` = the
    /// experiment's `seeds`.
    pub seeds: Option<Vec<u64>>,
}

/// How reports test decoders against the baseline.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportSettings {
    /// Decoder entry that others are compared with; `None` means the first entry.
    pub baseline: Option<String>,
    /// Bootstrap resamples for the mean-difference interval.
    pub bootstrap_samples: usize,
    /// Two-sided confidence level of the interval.
    pub confidence: f64,
    /// Seed of the bootstrap, so reports are reproducible.
    pub seed: u64,
}

impl Default for ReportSettings {
    fn default() -> Self {
        ReportSettings {
            baseline: None,
            bootstrap_samples: 10_000,
            confidence: 0.95,
            seed: 0,
        }
    }
}

/// A validated experiment: everything needed to expand it into runs.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// The config file it came from.
    pub file: PathBuf,
    /// Experiment name (letters, digits, `-`, `_`, `.`).
    pub name: String,
    /// Output directory, resolved against the config file's directory.
    pub output: PathBuf,
    /// Episodes run at once.
    pub threads: usize,
    /// The model runtime every episode plays on (`runtime`, default ONNX Runtime).
    pub runtime: ModelRuntime,
    /// Maximum environment steps per episode.
    pub episode_length: u64,
    /// Evaluation seeds, each run for every env and decoder variant.
    pub seeds: Vec<u64>,
    /// Environments with their models.
    pub envs: Vec<EnvEntry>,
    /// Decoder entries.
    pub decoders: Vec<DecoderEntry>,
    /// Grids over decoder parameters.
    pub sweeps: Vec<Sweep>,
    /// Resolved variants of each decoder entry (same order as `decoders`).
    pub variants: Vec<Vec<Variant>>,
    /// Report settings.
    pub report: ReportSettings,
}

/// Turns a byte span and message into a positioned error for one file.
pub(crate) struct Locator<'a> {
    pub file: &'a Path,
    pub text: &'a str,
    pub spans: SpanIndex,
}

impl Locator<'_> {
    /// An error at the value of `path` (dotted, with `[i]` indices).
    pub fn at(&self, path: &str, message: impl Into<String>) -> ConfigError {
        self.at_offset(self.spans.find(path).start, message)
    }

    fn at_offset(&self, offset: usize, message: impl Into<String>) -> ConfigError {
        let (line, column) = line_column(self.text, offset);
        ConfigError::At {
            file: self.file.to_path_buf(),
            line,
            column,
            message: message.into(),
        }
    }
}

/// The params of `variant` (of decoder entry `i`) resolved by the registry in each of `envs`:
/// the variant as written once, and again in every environment that overrides it. An error
/// points at the value that set the offending field (a sweep value, an `[env.params]` entry,
/// the entry's own params).
fn resolve_variant(
    loc: &Locator,
    validators: Validators<'_>,
    i: usize,
    entry: &DecoderEntry,
    variant: &Variant,
    envs: &[EnvEntry],
) -> Result<Vec<toml::Table>, ConfigError> {
    let resolve = |env: Option<(usize, &EnvEntry)>, params: &toml::Table| {
        validators
            .decoders
            .resolve(&entry.kind, params)
            .map_err(|e| resolve_error(loc, i, entry, variant, env, e))
    };
    let as_written = resolve(None, &variant.params)?;
    envs.iter()
        .enumerate()
        .map(|(j, env)| {
            if env.params.contains_key(&entry.name) {
                resolve(Some((j, env)), &env.resolve(&entry.name, &variant.params))
            } else {
                Ok(as_written.clone())
            }
        })
        .collect()
}

/// A registry error about a variant (in environment `env`, when that environment overrides
/// the entry), positioned at the config value that set the field.
fn resolve_error(
    loc: &Locator,
    i: usize,
    entry: &DecoderEntry,
    variant: &Variant,
    env: Option<(usize, &EnvEntry)>,
    e: ParamError,
) -> ConfigError {
    let over = env.and_then(|(j, env)| {
        let field = e.field.as_deref()?;
        let head = field.split(['.', '[']).next()?;
        env.params[&entry.name]
            .contains_key(head)
            .then(|| format!("env[{j}].params.{}.{field}", entry.name))
    });
    let path = match (&over, &e.field) {
        (Some(p), _) => p.clone(),
        (None, Some(field)) => variant
            .source_of(field)
            .unwrap_or_else(|| format!("decoder[{i}].params.{field}")),
        (None, None) => format!("decoder[{i}].params"),
    };
    let mut which = Vec::new();
    if !variant.swept.is_empty() {
        which.push(format!("variant {}", variant.label));
    }
    if let Some((_, env)) = env {
        which.push(format!("in {} / {}", env.id, env.dataset));
    }
    let which = if which.is_empty() {
        String::new()
    } else {
        format!(" ({})", which.join(", "))
    };
    loc.at(
        &path,
        format!(
            "decoder `{}` (kind `{}`){which}: {e}",
            entry.name, entry.kind
        ),
    )
}

/// Reads and validates `path`.
pub fn load(path: &Path, validators: Validators<'_>) -> Result<Experiment, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse(path, &text, validators)
}

/// Validates config `text` as if read from `file` (relative paths resolve against its directory).
pub fn parse(
    file: &Path,
    text: &str,
    validators: Validators<'_>,
) -> Result<Experiment, ConfigError> {
    let loc = Locator {
        file,
        text,
        spans: SpanIndex::build(text),
    };
    let raw: RawConfig = toml::from_str(text).map_err(|e| {
        let offset = e.span().map_or(0, |s| s.start);
        loc.at_offset(offset, e.message().trim().to_string())
    })?;
    let base = file.parent().unwrap_or(Path::new("")).to_path_buf();

    check_name(&loc, "name", &raw.name, true)?;
    if raw.output.trim().is_empty() {
        return Err(loc.at(
            "output",
            "`output` must be a directory path, got an empty string",
        ));
    }
    let threads = in_range(&loc, "threads", raw.threads, 1, MAX_THREADS)? as usize;
    let episode_length = in_range(
        &loc,
        "episode_length",
        raw.episode_length,
        1,
        MAX_EPISODE_LENGTH,
    )? as u64;
    let seeds = seeds(&loc, "seeds", &raw.seeds)?;
    let runtime = match &raw.runtime {
        None => ModelRuntime::default(),
        Some(name) => name.parse().map_err(|why: String| loc.at("runtime", why))?,
    };
    let mut envs = envs(&loc, &raw, &base, runtime, validators)?;
    let decoders = decoders(&loc, &raw, validators)?;
    let sweeps = parse_sweeps(&loc, &raw.sweep, &decoders)?;
    for (j, (env, raw_env)) in envs.iter_mut().zip(&raw.envs).enumerate() {
        env.params = env_overrides(&loc, j, &raw_env.params, &decoders, &sweeps)?;
    }
    let mut variants = Vec::with_capacity(decoders.len());
    for (i, entry) in decoders.iter().enumerate() {
        let mut entry_variants = decoder_variants(&loc, entry, &sweeps)?;
        for variant in &mut entry_variants {
            variant.resolved = resolve_variant(&loc, validators, i, entry, variant, &envs)?;
        }
        variants.push(entry_variants);
    }
    let report = report(&loc, &raw, &decoders)?;
    Ok(Experiment {
        file: file.to_path_buf(),
        name: raw.name,
        output: normalize(&base.join(&raw.output)),
        threads,
        runtime,
        episode_length,
        seeds,
        envs,
        decoders,
        sweeps,
        variants,
        report,
    })
}
