//! How returns are distributed: Gaussian fits per decoder (Figure 3) and every episode.

use std::path::Path;

use plotters::prelude::*;

use super::{color, padded, row_label, PlotResult, SIZE};
use crate::report::ResultSet;
use crate::stats::{mean, std};

pub(super) fn densities(set: &ResultSet, dataset: &str, path: &Path) -> PlotResult {
    let cells: Vec<(String, f64, f64)> = set
        .columns
        .iter()
        .filter_map(|c| {
            let r = set.returns(dataset, &c.label);
            (!r.is_empty()).then(|| (c.label.clone(), mean(&r), std(&r).max(1e-3)))
        })
        .collect();
    let lo = cells
        .iter()
        .map(|c| c.1 - 4.0 * c.2)
        .fold(f64::INFINITY, f64::min);
    let hi = cells
        .iter()
        .map(|c| c.1 + 4.0 * c.2)
        .fold(f64::NEG_INFINITY, f64::max);
    let pdf = |x: f64, m: f64, s: f64| {
        (-(x - m).powi(2) / (2.0 * s * s)).exp() / (s * (std::f64::consts::TAU).sqrt())
    };
    let top = cells.iter().map(|c| pdf(c.1, c.1, c.2)).fold(0.0, f64::max);
    let root = SVGBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{dataset}: Gaussian fit of normalised returns"),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(lo..hi, 0.0..top * 1.08)?;
    chart
        .configure_mesh()
        .x_desc("normalised return")
        .y_desc("density")
        .draw()?;
    for (i, (label, m, s)) in cells.iter().enumerate() {
        let col = color(i);
        let pts: Vec<(f64, f64)> = (0..=400)
            .map(|k| lo + (hi - lo) * k as f64 / 400.0)
            .map(|x| (x, pdf(x, *m, *s)))
            .collect();
        chart
            .draw_series(LineSeries::new(pts, col.stroke_width(2)))?
            .label(format!("{label} ({m:.1} ± {s:.1})"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

pub(super) fn returns(set: &ResultSet, dataset: &str, path: &Path) -> PlotResult {
    let labels: Vec<String> = set.columns.iter().map(|c| c.label.clone()).collect();
    let all: Vec<Vec<f64>> = labels.iter().map(|l| set.returns(dataset, l)).collect();
    let flat: Vec<f64> = all.iter().flatten().copied().collect();
    let (lo, hi) = padded(
        flat.iter().copied().fold(f64::INFINITY, f64::min),
        flat.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let n = labels.len();
    let root = SVGBackend::new(path, (SIZE.0, 120 + 50 * n as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{dataset}: normalised return per episode"),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(230)
        .build_cartesian_2d(lo..hi, -0.5..(n as f64 - 0.5))?;
    let fmt = row_label(&labels);
    chart
        .configure_mesh()
        .x_desc("normalised return")
        .y_labels(n.max(1) * 2 + 1)
        .y_label_formatter(&fmt)
        .disable_y_mesh()
        .draw()?;
    for (i, r) in all.iter().enumerate() {
        let col = color(i);
        // Deterministic vertical jitter so equal returns stay visible.
        let pts = r
            .iter()
            .enumerate()
            .map(|(k, &x)| (x, i as f64 + 0.25 * (((k * 7919) % 17) as f64 / 16.0 - 0.5)));
        chart.draw_series(pts.map(|p| Circle::new(p, 3, col.mix(0.7).filled())))?;
        if !r.is_empty() {
            let m = mean(r);
            chart.draw_series(std::iter::once(PathElement::new(
                vec![(m, i as f64 - 0.3), (m, i as f64 + 0.3)],
                BLACK.stroke_width(2),
            )))?;
        }
    }
    root.present()?;
    Ok(())
}
