//! Loading and validating an experiment config: every problem is reported with file, line and
//! column before any work starts.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use crate::error::ConfigError;
use crate::location::{line_column, SpanIndex};
use crate::schema::{RawConfig, RawSeeds};
use crate::sweep::{decoder_variants, parse_sweeps, Sweep, Variant};
use crate::validate::Validators;

/// Upper bounds that catch typos (a thousand threads, a billion steps) rather than limits of
/// the code.
const MAX_THREADS: i64 = 1024;
const MAX_EPISODE_LENGTH: i64 = 1_000_000;
const MAX_SEEDS: i64 = 100_000;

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
    let seeds = seeds(&loc, &raw.seeds)?;
    let envs = envs(&loc, &raw, &base, validators)?;
    let decoders = decoders(&loc, &raw, validators)?;
    let sweeps = parse_sweeps(&loc, &raw.sweep, &decoders)?;
    let mut variants = Vec::with_capacity(decoders.len());
    for (i, entry) in decoders.iter().enumerate() {
        let entry_variants = decoder_variants(&loc, entry, &sweeps)?;
        for variant in &entry_variants {
            if let Err(e) = validators.decoders.validate(&entry.kind, &variant.params) {
                let path = match &e.field {
                    Some(field) => variant
                        .source_of(field)
                        .unwrap_or_else(|| format!("decoder[{i}].params.{field}")),
                    None => format!("decoder[{i}].params"),
                };
                let which = if variant.swept.is_empty() {
                    String::new()
                } else {
                    format!(" (variant {})", variant.label)
                };
                return Err(loc.at(
                    &path,
                    format!(
                        "decoder `{}` (kind `{}`){which}: {e}",
                        entry.name, entry.kind
                    ),
                ));
            }
        }
        variants.push(entry_variants);
    }
    let report = report(&loc, &raw, &decoders)?;
    Ok(Experiment {
        file: file.to_path_buf(),
        name: raw.name,
        output: normalize(&base.join(&raw.output)),
        threads,
        episode_length,
        seeds,
        envs,
        decoders,
        sweeps,
        variants,
        report,
    })
}

/// Removes `.` and `name/..` pairs without touching the file system, so paths in listings
/// and manifests read as the researcher would write them.
fn normalize(p: &Path) -> PathBuf {
    use std::path::Component;
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir
                if matches!(out.components().next_back(), Some(Component::Normal(_))) =>
            {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}

fn in_range(loc: &Locator, path: &str, value: i64, lo: i64, hi: i64) -> Result<i64, ConfigError> {
    if value < lo || value > hi {
        return Err(loc.at(
            path,
            format!("`{path}` = {value} is out of range: allowed {lo}..={hi}"),
        ));
    }
    Ok(value)
}

/// Names become file names, table columns and sweep prefixes: keep them plain.
fn check_name(loc: &Locator, path: &str, name: &str, allow_dot: bool) -> Result<(), ConfigError> {
    let ok = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_' || (allow_dot && c == '.'));
    if !ok {
        let extra = if allow_dot { ", `.`" } else { "" };
        return Err(loc.at(
            path,
            format!("`{path}` = {name:?} is not a valid name: use ASCII letters, digits, `-`, `_`{extra}"),
        ));
    }
    Ok(())
}

fn seeds(loc: &Locator, raw: &RawSeeds) -> Result<Vec<u64>, ConfigError> {
    let seeds: Vec<u64> = match raw {
        RawSeeds::List(list) => {
            let mut out = Vec::with_capacity(list.len());
            for (i, &s) in list.iter().enumerate() {
                out.push(in_range(loc, &format!("seeds[{i}]"), s, 0, i64::MAX)? as u64);
            }
            out
        }
        RawSeeds::Range { start, count } => {
            let start = in_range(loc, "seeds.start", *start, 0, i64::MAX - MAX_SEEDS)? as u64;
            let count = in_range(loc, "seeds.count", *count, 1, MAX_SEEDS)? as u64;
            (start..start + count).collect()
        }
    };
    if seeds.is_empty() {
        return Err(loc.at("seeds", "`seeds` is empty: give at least one seed"));
    }
    let mut seen = BTreeSet::new();
    for (i, s) in seeds.iter().enumerate() {
        if !seen.insert(*s) {
            return Err(loc.at(&format!("seeds[{i}]"), format!("seed {s} is listed twice")));
        }
    }
    Ok(seeds)
}

fn envs(
    loc: &Locator,
    raw: &RawConfig,
    base: &Path,
    v: Validators<'_>,
) -> Result<Vec<EnvEntry>, ConfigError> {
    if raw.envs.is_empty() {
        return Err(loc.at(
            "",
            "no `[[env]]` entry: add at least one environment with its model",
        ));
    }
    let allowed = v.models.env_ids();
    let mut out: Vec<EnvEntry> = Vec::new();
    for (i, e) in raw.envs.iter().enumerate() {
        if !allowed.iter().any(|a| a == &e.id) {
            return Err(loc.at(
                &format!("env[{i}].id"),
                format!(
                    "unknown environment {:?}; allowed: {}",
                    e.id,
                    allowed.join(", ")
                ),
            ));
        }
        let model = normalize(&base.join(&e.model));
        let dataset = match &e.dataset {
            Some(d) => d.clone(),
            None => model
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
        };
        check_name(loc, &format!("env[{i}].dataset"), &dataset, true)?;
        if let Some(prev) = out.iter().find(|p| p.id == e.id && p.dataset == dataset) {
            return Err(loc.at(
                &format!("env[{i}]"),
                format!(
                    "env {} with dataset {} appears twice (first with model {})",
                    e.id,
                    dataset,
                    prev.model.display()
                ),
            ));
        }
        let info = v.models.check(&e.id, &model).map_err(|why| {
            loc.at(
                &format!("env[{i}].model"),
                format!(
                    "model {} does not fit environment {}: {why}",
                    model.display(),
                    e.id
                ),
            )
        })?;
        out.push(EnvEntry {
            id: e.id.clone(),
            dataset,
            model,
            model_hash: info.hash,
        });
    }
    Ok(out)
}

fn decoders(
    loc: &Locator,
    raw: &RawConfig,
    v: Validators<'_>,
) -> Result<Vec<DecoderEntry>, ConfigError> {
    if raw.decoders.is_empty() {
        return Err(loc.at("", "no `[[decoder]]` entry: add at least one decoder"));
    }
    let kinds = v.decoders.kinds();
    let mut out: Vec<DecoderEntry> = Vec::new();
    for (i, d) in raw.decoders.iter().enumerate() {
        check_name(loc, &format!("decoder[{i}].name"), &d.name, false)?;
        if out.iter().any(|p| p.name == d.name) {
            return Err(loc.at(
                &format!("decoder[{i}].name"),
                format!("decoder name {:?} is used twice", d.name),
            ));
        }
        if !kinds.iter().any(|k| k == &d.kind) {
            return Err(loc.at(
                &format!("decoder[{i}].kind"),
                format!(
                    "unknown decoder kind {:?}; allowed: {}",
                    d.kind,
                    kinds.join(", ")
                ),
            ));
        }
        out.push(DecoderEntry {
            name: d.name.clone(),
            kind: d.kind.clone(),
            params: d.params.clone(),
        });
    }
    Ok(out)
}

fn report(
    loc: &Locator,
    raw: &RawConfig,
    decoders: &[DecoderEntry],
) -> Result<ReportSettings, ConfigError> {
    let r = &raw.report;
    if let Some(b) = &r.baseline {
        if !decoders.iter().any(|d| &d.name == b) {
            let names: Vec<&str> = decoders.iter().map(|d| d.name.as_str()).collect();
            return Err(loc.at(
                "report.baseline",
                format!(
                    "baseline {b:?} is not a decoder entry; allowed: {}",
                    names.join(", ")
                ),
            ));
        }
    }
    let bootstrap_samples = in_range(
        loc,
        "report.bootstrap_samples",
        r.bootstrap_samples,
        100,
        10_000_000,
    )? as usize;
    if !(r.confidence > 0.5 && r.confidence < 1.0) {
        return Err(loc.at(
            "report.confidence",
            format!(
                "`report.confidence` = {} is out of range: allowed (0.5, 1)",
                r.confidence
            ),
        ));
    }
    let seed = in_range(loc, "report.seed", r.seed, 0, i64::MAX)? as u64;
    Ok(ReportSettings {
        baseline: r.baseline.clone(),
        bootstrap_samples,
        confidence: r.confidence,
        seed,
    })
}
