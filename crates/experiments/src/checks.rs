//! The range and consistency checks of a parsed config, each reporting at the offending value.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use crate::config::{DecoderEntry, EnvEntry, Locator, ReportSettings};
use crate::error::ConfigError;
use crate::model_runtime::ModelRuntime;
use crate::schema::{RawConfig, RawSeeds};
use crate::validate::Validators;

/// Upper bounds that catch typos (a thousand threads, a billion steps) rather than limits of
/// the code.
pub(crate) const MAX_THREADS: i64 = 1024;
pub(crate) const MAX_EPISODE_LENGTH: i64 = 1_000_000;
const MAX_SEEDS: i64 = 100_000;

/// Removes `.` and `name/..` pairs without touching the file system, so paths in listings
/// and manifests read as the researcher would write them.
pub(crate) fn normalize(p: &Path) -> PathBuf {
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

pub(crate) fn in_range(
    loc: &Locator,
    path: &str,
    value: i64,
    lo: i64,
    hi: i64,
) -> Result<i64, ConfigError> {
    if value < lo || value > hi {
        return Err(loc.at(
            path,
            format!("`{path}` = {value} is out of range: allowed {lo}..={hi}"),
        ));
    }
    Ok(value)
}

/// Names become file names, table columns and sweep prefixes: keep them plain.
pub(crate) fn check_name(
    loc: &Locator,
    path: &str,
    name: &str,
    allow_dot: bool,
) -> Result<(), ConfigError> {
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

/// The seeds written at `key` (`seeds`, or a decoder's `decoder[i].seeds`).
pub(crate) fn seeds(loc: &Locator, key: &str, raw: &RawSeeds) -> Result<Vec<u64>, ConfigError> {
    let seeds: Vec<u64> = match raw {
        RawSeeds::List(list) => {
            let mut out = Vec::with_capacity(list.len());
            for (i, &s) in list.iter().enumerate() {
                out.push(in_range(loc, &format!("{key}[{i}]"), s, 0, i64::MAX)? as u64);
            }
            out
        }
        RawSeeds::Range { start, count } => {
            let start = in_range(
                loc,
                &format!("{key}.start"),
                *start,
                0,
                i64::MAX - MAX_SEEDS,
            )? as u64;
            let count = in_range(loc, &format!("{key}.count"), *count, 1, MAX_SEEDS)? as u64;
            (start..start + count).collect()
        }
    };
    if seeds.is_empty() {
        return Err(loc.at(key, format!("`{key}` is empty: give at least one seed")));
    }
    let mut seen = BTreeSet::new();
    for (i, s) in seeds.iter().enumerate() {
        if !seen.insert(*s) {
            return Err(loc.at(&format!("{key}[{i}]"), format!("seed {s} is listed twice")));
        }
    }
    Ok(seeds)
}

pub(crate) fn envs(
    loc: &Locator,
    raw: &RawConfig,
    base: &Path,
    runtime: ModelRuntime,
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
        let info = v.models.check(&e.id, &model, runtime).map_err(|why| {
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
            params: Default::default(),
        });
    }
    Ok(out)
}

pub(crate) fn decoders(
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
        let own_seeds = d
            .seeds
            .as_ref()
            .map(|raw| seeds(loc, &format!("decoder[{i}].seeds"), raw))
            .transpose()?;
        out.push(DecoderEntry {
            name: d.name.clone(),
            kind: d.kind.clone(),
            params: d.params.clone(),
            seeds: own_seeds,
        });
    }
    Ok(out)
}

pub(crate) fn report(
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
