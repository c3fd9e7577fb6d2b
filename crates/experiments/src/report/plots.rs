//! SVG plots (no system fonts needed: text is written as SVG text): Gaussian densities of the
//! returns per dataset (the paper's Figure 3), return distributions, ablation curves over swept
//! parameters, effective beam width over an episode, and time per planning step by component.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::table::table1;
use super::ResultSet;
use crate::error::ExperimentError;
use crate::stats::{mean, std};
use crate::sweep::plain;

type PlotResult = Result<(), Box<dyn std::error::Error>>;

const SIZE: (u32, u32) = (900, 540);

/// Writes every plot the records support into `dir`; returns the files.
pub fn write_plots(set: &ResultSet, dir: &Path) -> Result<Vec<PathBuf>, ExperimentError> {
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
            &|p| ablation(set, &decoder, &key, p),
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

fn color(i: usize) -> RGBColor {
    let c = Palette99::pick(i).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

fn padded(lo: f64, hi: f64) -> (f64, f64) {
    let span = (hi - lo).abs().max(1e-6);
    (lo - 0.05 * span, hi + 0.05 * span)
}

fn densities(set: &ResultSet, dataset: &str, path: &Path) -> PlotResult {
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

/// Horizontal categorical axis helper: rows `0..n`, labelled by `labels`.
fn row_label(labels: &[String]) -> impl Fn(&f64) -> String + '_ {
    move |y: &f64| {
        let i = y.round();
        if (y - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
            labels[i as usize].clone()
        } else {
            String::new()
        }
    }
}

fn returns(set: &ResultSet, dataset: &str, path: &Path) -> PlotResult {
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

/// `(decoder, key)` for every swept key whose values are all numbers.
fn ablation_keys(set: &ResultSet) -> Vec<(String, String)> {
    let mut keys: Vec<(String, String)> = Vec::new();
    for c in &set.columns {
        for (k, v) in &c.swept {
            let numeric = v.is_float() || v.is_integer();
            let pair = (c.decoder.clone(), k.clone());
            if numeric && !keys.contains(&pair) {
                keys.push(pair);
            }
        }
    }
    keys.retain(|(d, k)| {
        set.columns.iter().filter(|c| &c.decoder == d).all(|c| {
            c.swept
                .get(k)
                .is_some_and(|v| v.is_float() || v.is_integer())
        })
    });
    keys
}

fn as_f64(v: &toml::Value) -> f64 {
    v.as_float()
        .or_else(|| v.as_integer().map(|i| i as f64))
        .unwrap_or(f64::NAN)
}

fn ablation(set: &ResultSet, decoder: &str, key: &str, path: &Path) -> PlotResult {
    let t = table1(set);
    // One curve per combination of the other swept keys.
    let mut curves: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for (j, c) in set.columns.iter().enumerate() {
        if c.decoder != decoder {
            continue;
        }
        let (Some(v), Some(score)) = (c.swept.get(key), t.average[j]) else {
            continue;
        };
        let rest: Vec<String> = c
            .swept
            .iter()
            .filter(|(k, _)| k.as_str() != key)
            .map(|(k, x)| format!("{k}={}", plain(x)))
            .collect();
        let name = if rest.is_empty() {
            decoder.to_string()
        } else {
            rest.join(",")
        };
        curves.entry(name).or_default().push((as_f64(v), score));
    }
    let xs: Vec<f64> = curves.values().flatten().map(|p| p.0).collect();
    let (xmin, xmax) = (
        xs.iter().copied().fold(f64::INFINITY, f64::min),
        xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let log = xmin > 0.0 && xmax / xmin >= 10.0;
    let tx = |x: f64| if log { x.log10() } else { x };
    let ys: Vec<f64> = curves.values().flatten().map(|p| p.1).collect();
    let (x0, x1) = padded(tx(xmin), tx(xmax));
    let (y0, y1) = padded(
        ys.iter().copied().fold(f64::INFINITY, f64::min),
        ys.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let root = SVGBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{decoder}: average normalised return against {key}"),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    let xdesc = if log {
        format!("log10({key})")
    } else {
        key.to_string()
    };
    chart
        .configure_mesh()
        .x_desc(xdesc)
        .y_desc("average normalised return")
        .draw()?;
    for (i, (name, mut pts)) in curves.into_iter().enumerate() {
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let pts: Vec<(f64, f64)> = pts.into_iter().map(|(x, y)| (tx(x), y)).collect();
        let col = color(i);
        chart
            .draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
        chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 4, col.filled())))?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

fn beam_width(set: &ResultSet, path: &Path) -> PlotResult {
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

fn step_time(set: &ResultSet, path: &Path) -> PlotResult {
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
