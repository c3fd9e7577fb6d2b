//! SVG plots (no system fonts needed: text is written as SVG text): Gaussian densities of the
//! returns per dataset (the paper's Figure 3), return distributions, ablation curves over swept
//! parameters, effective beam width over an episode, and time per planning step by component.

mod ablation;
mod diagnostics;
mod distributions;

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::ResultSet;
use crate::error::ExperimentError;
use ablation::{ablation, ablation_keys};
use diagnostics::{beam_width, step_time};
use distributions::{densities, returns};

type PlotResult = Result<(), Box<dyn std::error::Error>>;

const SIZE: (u32, u32) = (900, 540);

/// Writes every plot the records support into `dir`; returns the files. Ablation plots draw the
/// `baseline` column's average as a horizontal reference line.
pub fn write_plots(
    set: &ResultSet,
    baseline: &str,
    dir: &Path,
) -> Result<Vec<PathBuf>, ExperimentError> {
    std::fs::create_dir_all(dir).map_err(|source| ExperimentError::Write {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut files = Vec::new();
    let mut emit = |name: String, f: &dyn Fn(&Path) -> PlotResult| -> Result<(), ExperimentError> {
        let path = dir.join(name);
        f(&path).map_err(|e| ExperimentError::Report(format!("plot {}: {e}", path.display())))?;
        files.push(path);
        Ok(())
    };
    for d in &set.datasets {
        emit(format!("density-{d}.svg"), &|p| densities(set, d, p))?;
        emit(format!("returns-{d}.svg"), &|p| returns(set, d, p))?;
    }
    for (decoder, key) in ablation_keys(set) {
        emit(
            format!("ablation-{decoder}-{}.svg", key.replace('.', "_")),
            &|p| ablation(set, &decoder, &key, baseline, p),
        )?;
    }
    if set
        .records
        .iter()
        .any(|r| r.series.contains_key("effective_beam_width"))
    {
        emit("beam-width.svg".into(), &|p| beam_width(set, p))?;
    }
    if set
        .records
        .iter()
        .any(|r| !r.timing.components_mean_s.is_empty())
    {
        emit("step-time.svg".into(), &|p| step_time(set, p))?;
    }
    Ok(files)
}

pub(super) fn color(i: usize) -> RGBColor {
    let c = Palette99::pick(i).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

pub(super) fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let span = (hi - lo).abs().max(1e-6);
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// Horizontal categorical axis helper: rows `0..n`, labelled by `labels`.
pub(super) fn row_label(labels: &[String]) -> impl Fn(&f64) -> String + '_ {
    move |y: &f64| {
        let i = y.round();
        if (y - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
            labels[i as usize].clone()
        } else {
            String::new()
        }
    }
}
