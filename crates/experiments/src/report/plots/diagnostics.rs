//! Decoder internals over an episode: effective beam width and time per step by component.

use std::collections::BTreeMap;
use std::path::Path;

use plotters::prelude::*;

use super::{color, padded, row_label, PlotResult, SIZE};
use crate::report::ResultSet;
use crate::stats::mean;

pub(super) fn beam_width(set: &ResultSet, path: &Path) -> PlotResult {
    let mut lines: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for c in &set.columns {
        let series: Vec<&Vec<f64>> = set
            .records
            .iter()
            .filter(|r| r.variant == c.label)
            .filter_map(|r| r.series.get("effective_beam_width"))
            .collect();
        let len = series.iter().map(|s| s.len()).max().unwrap_or(0);
        if len == 0 {
            continue;
        }
        let pts = (0..len)
            .map(|t| {
                let v: Vec<f64> = series.iter().filter_map(|s| s.get(t).copied()).collect();
                (t as f64, mean(&v))
            })
            .collect();
        lines.push((c.label.clone(), pts));
    }
    let xmax = lines.iter().map(|l| l.1.len()).max().unwrap_or(1) as f64;
    let ys: Vec<f64> = lines.iter().flat_map(|l| l.1.iter().map(|p| p.1)).collect();
    let (y0, y1) = padded(
        0.0f64.min(ys.iter().copied().fold(f64::INFINITY, f64::min)),
        ys.iter().copied().fold(1.0, f64::max),
    );
    let root = SVGBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Effective beam width over an episode (mean over episodes)",
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..xmax, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("planning step")
        .y_desc("effective beam width")
        .draw()?;
    for (i, (label, pts)) in lines.into_iter().enumerate() {
        let col = color(i);
        chart
            .draw_series(LineSeries::new(pts, col.stroke_width(2)))?
            .label(label)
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

pub(super) fn step_time(set: &ResultSet, path: &Path) -> PlotResult {
    let labels: Vec<String> = set.columns.iter().map(|c| c.label.clone()).collect();
    let mut components: Vec<String> = Vec::new();
    let mut bars: Vec<BTreeMap<String, f64>> = Vec::new();
    for l in &labels {
        let recs: Vec<_> = set.records.iter().filter(|r| &r.variant == l).collect();
        let mut m: BTreeMap<String, f64> = BTreeMap::new();
        for r in &recs {
            for (k, v) in &r.timing.components_mean_s {
                *m.entry(k.clone()).or_insert(0.0) += v * 1e3 / recs.len() as f64;
                if !components.contains(k) {
                    components.push(k.clone());
                }
            }
        }
        bars.push(m);
    }
    let xmax = bars
        .iter()
        .map(|b| b.values().sum::<f64>())
        .fold(0.0, f64::max)
        .max(1e-6)
        * 1.1;
    let n = labels.len();
    let root = SVGBackend::new(path, (SIZE.0, 140 + 50 * n as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Time per planning step by component (mean)",
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(230)
        .build_cartesian_2d(0.0..xmax, -0.5..(n as f64 - 0.5))?;
    let fmt = row_label(&labels);
    chart
        .configure_mesh()
        .x_desc("milliseconds per step")
        .y_labels(n.max(1) * 2 + 1)
        .y_label_formatter(&fmt)
        .disable_y_mesh()
        .draw()?;
    for (ci, comp) in components.iter().enumerate() {
        let col = color(ci);
        let rects: Vec<Rectangle<(f64, f64)>> = bars
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let start: f64 = components[..ci].iter().filter_map(|k| b.get(k)).sum();
                let w = b.get(comp).copied().unwrap_or(0.0);
                Rectangle::new(
                    [(start, i as f64 - 0.3), (start + w, i as f64 + 0.3)],
                    col.filled(),
                )
            })
            .collect();
        chart
            .draw_series(rects)?
            .label(comp.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], col.filled()));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
