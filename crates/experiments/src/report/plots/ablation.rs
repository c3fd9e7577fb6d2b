//! Score against a swept parameter.

use std::collections::BTreeMap;
use std::path::Path;

use plotters::prelude::*;

use super::{color, padded, PlotResult, SIZE};
use crate::report::table::table1;
use crate::report::ResultSet;
use crate::sweep::plain;

/// `(decoder, key)` for every swept key whose values are all numbers.
pub(super) fn ablation_keys(set: &ResultSet) -> Vec<(String, String)> {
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

pub(super) fn ablation(
    set: &ResultSet,
    decoder: &str,
    key: &str,
    baseline: &str,
    path: &Path,
) -> PlotResult {
    let t = table1(set);
    let reference = set
        .columns
        .iter()
        .position(|c| c.label == baseline && c.decoder != decoder)
        .and_then(|j| t.average[j]);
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
    let ys: Vec<f64> = curves
        .values()
        .flatten()
        .map(|p| p.1)
        .chain(reference)
        .collect();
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
    if let Some(y) = reference {
        let style = BLACK.stroke_width(3);
        chart
            .draw_series(LineSeries::new([(x0, y), (x1, y)], style))?
            .label(format!("{baseline} (baseline)"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
