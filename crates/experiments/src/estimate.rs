//! What is left of an experiment, in core-hours, from the episodes it has already finished.
//!
//! Runs group into cells: one dataset row and one decoder variant. A cell's pending runs are
//! priced at the mean `timing.episode_s` of the cell's finished records (every seed finished so
//! far, selected or not). A cell with no finished record is priced from a second results
//! directory of short runs (`step_times`, e.g. a few steps of each cell), at its records' mean
//! `timing.step_mean_s` times the run's full `episode_length`: an upper bound on length, from
//! step times that start with a context still filling. A cell with neither stays unpriced, and
//! is counted as such.
//!
//! One episode's `episode_s` is one core's time when the episode runs one model thread, as
//! the shipped experiments do; an episode given more model threads uses more cores than this
//! counts.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use crate::config::Experiment;
use crate::error::{ExperimentError, StoreError};
use crate::plan::{expand, RunSpec};
use crate::runner::{check_datasets, check_decoders, done_record, is_done, Selection};
use crate::shard::Shard;
use crate::store::{read_all, RECORDS_DIR};

/// How a cell's pending runs are priced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Basis {
    /// The mean `episode_s` of the cell's finished records.
    Finished {
        /// Finished records of the cell.
        episodes: usize,
        /// Their mean `timing.episode_s`.
        mean_episode_s: f64,
    },
    /// Short runs' mean `step_mean_s` times the full episode length.
    StepTimes {
        /// Records of the cell in the step-times directory.
        episodes: usize,
        /// Their mean `timing.step_mean_s`.
        step_s: f64,
        /// The runs' `episode_length`.
        steps: u64,
    },
}

impl Basis {
    /// Seconds one pending run of the cell is expected to take.
    pub fn run_s(&self) -> f64 {
        match *self {
            Basis::Finished { mean_episode_s, .. } => mean_episode_s,
            Basis::StepTimes { step_s, steps, .. } => step_s * steps as f64,
        }
    }
}

/// One dataset row and decoder variant of an experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct CellEstimate {
    /// Dataset label.
    pub dataset: String,
    /// Decoder variant label.
    pub variant: String,
    /// Selected runs of the cell.
    pub runs: usize,
    /// Selected runs already finished.
    pub done: usize,
    /// How its pending runs are priced; `None` when nothing prices them.
    pub basis: Option<Basis>,
}

impl CellEstimate {
    /// Selected runs not yet finished.
    pub fn pending(&self) -> usize {
        self.runs - self.done
    }

    /// Core-seconds the pending runs are expected to take, when priced.
    pub fn left_s(&self) -> Option<f64> {
        self.basis.map(|b| b.run_s() * self.pending() as f64)
    }
}

/// The estimate of every selected cell, in the experiment's order.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Cells with at least one selected run.
    pub cells: Vec<CellEstimate>,
    /// Episodes the experiment runs at once (its `threads`).
    pub threads: usize,
}

impl Estimate {
    /// Selected runs not yet finished.
    pub fn pending(&self) -> usize {
        self.cells.iter().map(CellEstimate::pending).sum()
    }

    /// Pending runs in cells that nothing prices.
    pub fn unpriced(&self) -> usize {
        self.cells
            .iter()
            .filter(|c| c.basis.is_none())
            .map(CellEstimate::pending)
            .sum()
    }

    /// Core-hours of the priced pending runs.
    pub fn core_hours_left(&self) -> f64 {
        self.cells
            .iter()
            .filter_map(CellEstimate::left_s)
            .sum::<f64>()
            / 3600.0
    }

    /// The estimate as a table, one line per cell, then the totals.
    pub fn render(&self) -> String {
        let mut out = String::new();
        out.push_str("dataset                      decoder                          runs  done  pending  basis                               core-h left\n");
        for c in &self.cells {
            let basis = match c.basis {
                Some(Basis::Finished {
                    episodes,
                    mean_episode_s,
                }) => format!("{episodes} finished, {mean_episode_s:.0} s each"),
                Some(Basis::StepTimes {
                    episodes,
                    step_s,
                    steps,
                }) => format!("{step_s:.3} s/step x {steps} ({episodes} short)"),
                None => "none".to_string(),
            };
            let left = c
                .left_s()
                .map_or_else(|| "-".to_string(), |s| format!("{:.2}", s / 3600.0));
            let _ = writeln!(
                out,
                "{:<28} {:<32} {:>4} {:>5} {:>8}  {:<35} {:>11}",
                c.dataset,
                c.variant,
                c.runs,
                c.done,
                c.pending(),
                basis,
                left
            );
        }
        let hours = self.core_hours_left();
        let _ = writeln!(
            out,
            "{} runs pending: about {hours:.1} core-hours, about {:.1} hours at {} episodes at once",
            self.pending(),
            hours / self.threads.max(1) as f64,
            self.threads
        );
        let unpriced = self.unpriced();
        if unpriced > 0 {
            let _ = writeln!(
                out,
                "{unpriced} of them in cells with no finished episode are not counted (--step-times DIR prices them)"
            );
        }
        out
    }
}

/// Estimates what `exp`'s selected runs in `shard` have left, from its own records and, for
/// cells without any, from the records under `step_times`.
pub fn estimate(
    exp: &Experiment,
    shard: Option<Shard>,
    selection: &Selection<'_>,
    step_times: Option<&Path>,
) -> Result<Estimate, ExperimentError> {
    check_datasets(exp, selection.datasets)?;
    check_decoders(exp, selection.decoders)?;
    let shard = shard.unwrap_or(Shard::ALL);
    let done = read_all(&exp.output)?;
    let short = match step_times {
        Some(dir) => step_time_records(dir)?,
        None => BTreeMap::new(),
    };
    let all = expand(exp);
    let mut cells: Vec<CellEstimate> = Vec::new();
    for (key, runs) in by_cell(&all) {
        let selected: Vec<&RunSpec> = runs
            .iter()
            .copied()
            .filter(|r| shard.contains(&r.run_id) && selection.holds(exp, r))
            .collect();
        if selected.is_empty() {
            continue;
        }
        let finished: Vec<f64> = runs
            .iter()
            .filter_map(|r| done_record(&done, r))
            .map(|s| s.record.timing.episode_s)
            .collect();
        let basis = match mean(&finished) {
            Some(mean_episode_s) => Some(Basis::Finished {
                episodes: finished.len(),
                mean_episode_s,
            }),
            None => short.get(&key).and_then(|steps| {
                mean(steps).map(|step_s| Basis::StepTimes {
                    episodes: steps.len(),
                    step_s,
                    steps: selected[0].episode_length,
                })
            }),
        };
        cells.push(CellEstimate {
            dataset: key.0,
            variant: key.1,
            runs: selected.len(),
            done: selected.iter().filter(|r| is_done(&done, r)).count(),
            basis,
        });
    }
    Ok(Estimate {
        cells,
        threads: exp.threads,
    })
}

/// The runs of each (dataset, variant) cell, cells in the experiment's order.
fn by_cell(all: &[RunSpec]) -> Vec<((String, String), Vec<&RunSpec>)> {
    let mut cells: Vec<((String, String), Vec<&RunSpec>)> = Vec::new();
    for run in all {
        let key = (run.dataset.clone(), run.variant.clone());
        match cells.iter_mut().find(|(k, _)| *k == key) {
            Some((_, runs)) => runs.push(run),
            None => cells.push((key, vec![run])),
        }
    }
    cells
}

/// Each (dataset, variant) cell's `step_mean_s` values in the results directory `dir`.
fn step_time_records(dir: &Path) -> Result<BTreeMap<(String, String), Vec<f64>>, StoreError> {
    if !dir.join(RECORDS_DIR).is_dir() && !dir.join("manifest.json").is_file() {
        return Err(StoreError::NotResults {
            path: dir.to_path_buf(),
        });
    }
    let mut steps: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for s in read_all(dir)?.into_values() {
        steps
            .entry((s.record.dataset, s.record.variant))
            .or_default()
            .push(s.record.timing.step_mean_s);
    }
    Ok(steps)
}

fn mean(xs: &[f64]) -> Option<f64> {
    (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
}
