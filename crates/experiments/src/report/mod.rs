//! Reports from a results directory: the paper's Table 1 (Markdown and CSV), significance of
//! each decoder against the baseline, time and search diagnostics per decoder, what decided
//! PBS's portfolio weights, and SVG plots.

mod costs;
mod plots;
mod portfolio;
mod significance;
mod table;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::config::ReportSettings;
use crate::error::ExperimentError;
use crate::manifest::write_atomic;
use crate::record::EpisodeRecord;
use crate::store::read_all;

pub use costs::{cost_rows, CostRow};
pub use plots::write_plots;
pub use portfolio::{portfolio_rows, PortfolioRow};
pub use significance::{average_comparisons, significance, AverageComparison, Comparison};
pub use table::{table1, Table1};

/// How a report compares decoders; usually read from the results' `manifest.json`.
pub type ReportOptions = ReportSettings;

impl ReportSettings {
    /// The `[report]` settings recorded in `<results>/manifest.json`, or the defaults when the
    /// directory has no manifest (e.g. hand-assembled records).
    pub fn from_manifest(results: &Path) -> Result<ReportSettings, ExperimentError> {
        let Some(m) = read_manifest(results)? else {
            return Ok(ReportSettings::default());
        };
        let r = &m["report"];
        let d = ReportSettings::default();
        Ok(ReportSettings {
            baseline: r["baseline"].as_str().map(String::from),
            bootstrap_samples: r["bootstrap_samples"]
                .as_u64()
                .map_or(d.bootstrap_samples, |v| v as usize),
            confidence: r["confidence"].as_f64().unwrap_or(d.confidence),
            seed: r["seed"].as_u64().unwrap_or(d.seed),
        })
    }
}

fn read_manifest(results: &Path) -> Result<Option<serde_json::Value>, ExperimentError> {
    let path = results.join("manifest.json");
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path)
        .map_err(|e| ExperimentError::Report(format!("{}: {e}", path.display())))?;
    let manifest: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| ExperimentError::Report(format!("{}: {e}", path.display())))?;
    check_planned_runs(&path, &manifest)?;
    Ok(Some(manifest))
}

/// Every planned run in the manifest has a variant label and swept values of the records'
/// shape, so relabelling a record never half-applies.
fn check_planned_runs(path: &Path, manifest: &serde_json::Value) -> Result<(), ExperimentError> {
    let Some(runs) = manifest.get("runs") else {
        return Ok(()); // written before runs were recorded: records keep their own labels
    };
    let bad = |id: &str, why: String| {
        ExperimentError::Report(format!("{}: runs.{id}: {why}", path.display()))
    };
    let runs = runs
        .as_object()
        .ok_or_else(|| bad("", "not a table of run ids".into()))?;
    for (id, planned) in runs {
        if planned["variant"].as_str().is_none() {
            return Err(bad(id, "no string `variant`".into()));
        }
        serde_json::from_value::<BTreeMap<String, toml::Value>>(planned["swept"].clone())
            .map_err(|e| bad(id, format!("`swept` is not a table of values: {e}")))?;
    }
    Ok(())
}

/// A decoder variant as a table column.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    /// Variant label.
    pub label: String,
    /// Decoder entry name.
    pub decoder: String,
    /// Decoder kind.
    pub kind: String,
    /// Swept values.
    pub swept: BTreeMap<String, toml::Value>,
}

/// Records arranged by dataset (rows) and decoder variant (columns), in config order.
#[derive(Debug, Clone)]
pub struct ResultSet {
    /// Row labels.
    pub datasets: Vec<String>,
    /// Columns.
    pub columns: Vec<Column>,
    /// All records.
    pub records: Vec<EpisodeRecord>,
}

impl ResultSet {
    /// Arranges `records`; `manifest` (if any) gives the config's order of rows and columns,
    /// anything else is sorted by name. A record whose run id (or legacy id, for a record made
    /// before ids hashed resolved params) is in the manifest's plan takes that plan's variant
    /// label and swept values, whatever experiment wrote it.
    pub fn new(mut records: Vec<EpisodeRecord>, manifest: Option<&serde_json::Value>) -> Self {
        if let Some(m) = manifest {
            let legacy = crate::manifest::legacy_map(m);
            if let Some(runs) = m["runs"].as_object() {
                for r in &mut records {
                    let id = legacy.get(&r.run_id).unwrap_or(&r.run_id);
                    relabel(r, runs.get(id));
                }
            }
        }
        let mut datasets: Vec<String> = Vec::new();
        let mut order: Vec<String> = Vec::new();
        if let Some(m) = manifest {
            for e in m["envs"].as_array().into_iter().flatten() {
                if let Some(d) = e["dataset"].as_str() {
                    datasets.push(d.to_string());
                }
            }
            for d in m["decoders"].as_array().into_iter().flatten() {
                for v in d["variants"].as_array().into_iter().flatten() {
                    if let Some(l) = v["label"].as_str() {
                        order.push(l.to_string());
                    }
                }
            }
        }
        let mut extra_rows: Vec<String> = records
            .iter()
            .map(|r| r.dataset.clone())
            .filter(|d| !datasets.contains(d))
            .collect();
        extra_rows.sort();
        extra_rows.dedup();
        datasets.extend(extra_rows);
        datasets.retain(|d| records.iter().any(|r| &r.dataset == d));
        let mut columns: Vec<Column> = Vec::new();
        let mut seen: Vec<&EpisodeRecord> = records.iter().collect();
        seen.sort_by_key(|r| {
            (
                order
                    .iter()
                    .position(|l| l == &r.variant)
                    .unwrap_or(usize::MAX),
                r.variant.clone(),
            )
        });
        for r in seen {
            if !columns.iter().any(|c| c.label == r.variant) {
                columns.push(Column {
                    label: r.variant.clone(),
                    decoder: r.decoder.clone(),
                    kind: r.decoder_kind.clone(),
                    swept: r.swept.clone(),
                });
            }
        }
        ResultSet {
            datasets,
            columns,
            records,
        }
    }

    /// Every non-empty cell in row and column order: (dataset, variant label, its records).
    pub fn cells(&self) -> impl Iterator<Item = (&str, &str, Vec<&EpisodeRecord>)> + '_ {
        self.datasets.iter().flat_map(move |d| {
            self.columns.iter().filter_map(move |c| {
                let recs: Vec<&EpisodeRecord> = self
                    .records
                    .iter()
                    .filter(|r| &r.dataset == d && r.variant == c.label)
                    .collect();
                (!recs.is_empty()).then_some((d.as_str(), c.label.as_str(), recs))
            })
        })
    }

    /// Normalised returns of one cell, ordered by seed.
    pub fn returns(&self, dataset: &str, variant: &str) -> Vec<f64> {
        let mut v: Vec<(u64, f64)> = self
            .records
            .iter()
            .filter(|r| r.dataset == dataset && r.variant == variant)
            .map(|r| (r.seed, r.normalized_return))
            .collect();
        v.sort_by_key(|x| x.0);
        v.into_iter().map(|x| x.1).collect()
    }

    /// The baseline column: `name` as a variant label or decoder entry (its first variant);
    /// by default the first `beam` column, else the first column.
    pub fn baseline(&self, name: Option<&str>) -> Result<&Column, ExperimentError> {
        match name {
            Some(n) => self
                .columns
                .iter()
                .find(|c| c.label == n)
                .or_else(|| self.columns.iter().find(|c| c.decoder == n))
                .ok_or_else(|| {
                    let labels: Vec<&str> = self.columns.iter().map(|c| c.label.as_str()).collect();
                    ExperimentError::Report(format!(
                        "baseline {n:?} has no records; columns: {}",
                        labels.join(", ")
                    ))
                }),
            None => self
                .columns
                .iter()
                .find(|c| c.kind == "beam")
                .or(self.columns.first())
                .ok_or_else(|| ExperimentError::Report("no records".into())),
        }
    }
}

/// Gives `record` the variant label and swept values its run has in the manifest's plan.
fn relabel(record: &mut EpisodeRecord, planned: Option<&serde_json::Value>) {
    let Some(label) = planned.and_then(|p| p["variant"].as_str()) else {
        return;
    };
    if record.variant == label {
        return;
    }
    // checked by `check_planned_runs` when the manifest was read
    let swept = planned
        .map(|p| p["swept"].clone())
        .and_then(|s| serde_json::from_value(s).ok());
    tracing::debug!(run_id = %record.run_id, from = %record.variant, to = %label, "relabelled record");
    record.variant = label.to_string();
    if let Some(swept) = swept {
        record.swept = swept;
    }
}

/// Loads the records and manifest of `results`.
pub fn load_results(results: &Path) -> Result<ResultSet, ExperimentError> {
    let records: Vec<EpisodeRecord> = read_all(results)?.into_values().map(|s| s.record).collect();
    if records.is_empty() {
        return Err(ExperimentError::Report(format!(
            "{} holds no records",
            results.display()
        )));
    }
    check_one_model_per_dataset(results, &records)?;
    let manifest = read_manifest(results)?;
    Ok(ResultSet::new(records, manifest.as_ref()))
}

/// Refuses a results directory whose records for one (env, dataset) row come from different
/// models (e.g. episodes before and after the model was re-calibrated): their returns would be
/// averaged into one Table 1 cell.
fn check_one_model_per_dataset(
    results: &Path,
    records: &[EpisodeRecord],
) -> Result<(), ExperimentError> {
    let mut hashes: BTreeMap<(&str, &str), BTreeMap<&str, usize>> = BTreeMap::new();
    for r in records {
        *hashes
            .entry((&r.env, &r.dataset))
            .or_default()
            .entry(&r.provenance.model_hash)
            .or_default() += 1;
    }
    for ((env, dataset), models) in hashes {
        if models.len() > 1 {
            let list: Vec<String> = models
                .iter()
                .map(|(h, n)| format!("{h} ({n} episodes)"))
                .collect();
            return Err(ExperimentError::Report(format!(
                "{}: the records of {env} / {dataset} come from {} different models: {}; \
                 move the episodes of the models not wanted out of records/",
                results.display(),
                models.len(),
                list.join(", ")
            )));
        }
    }
    Ok(())
}

/// Writes `table1.md`, `table1.csv`, `significance.md`, `significance.csv`, `costs.md`,
/// `costs.csv`, `portfolio.md` and `portfolio.csv` (when records carry PBS's portfolio
/// spreads) and `plots/*.svg` into `out`; returns the files written.
pub fn write_report(
    results: &Path,
    out: &Path,
    options: &ReportOptions,
) -> Result<Vec<PathBuf>, ExperimentError> {
    let set = load_results(results)?;
    let mut files = Vec::new();
    let mut put = |name: &str, text: String| -> Result<(), ExperimentError> {
        let p = out.join(name);
        write_atomic(&p, &text)?;
        files.push(p);
        Ok(())
    };
    let t = table1(&set);
    put("table1.md", t.markdown())?;
    put("table1.csv", t.csv())?;
    let baseline = set.baseline(options.baseline.as_deref())?.label.clone();
    let cmp = significance(&set, &baseline, options);
    let avg = average_comparisons(&set, &baseline, options);
    put(
        "significance.md",
        significance::markdown(&cmp, &baseline, options)
            + &significance::average_markdown(&avg, &baseline, options),
    )?;
    put("significance.csv", significance::csv(&cmp))?;
    let rows = cost_rows(&set);
    put("costs.md", costs::markdown(&rows))?;
    put("costs.csv", costs::csv(&rows))?;
    let portfolios = portfolio_rows(&set);
    if !portfolios.is_empty() {
        put("portfolio.md", portfolio::markdown(&portfolios))?;
        put("portfolio.csv", portfolio::csv(&portfolios))?;
    }
    files.extend(write_plots(&set, &baseline, &out.join("plots"))?);
    Ok(files)
}
