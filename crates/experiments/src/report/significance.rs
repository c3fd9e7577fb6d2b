//! Each decoder against the baseline, per dataset: Welch's t-test and a bootstrap interval of
//! the difference of mean normalised returns.

use super::table::csv_field;
use super::{ReportOptions, ResultSet};
use crate::stats::{bootstrap_avg_diff, bootstrap_diff, mean, std, welch, Welch};

/// One decoder-vs-baseline comparison on one dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// Dataset.
    pub dataset: String,
    /// Decoder variant compared.
    pub decoder: String,
    /// Its episodes.
    pub n: usize,
    /// Baseline episodes.
    pub n_baseline: usize,
    /// `mean(decoder) - mean(baseline)`.
    pub diff: f64,
    /// Bootstrap interval of `diff`.
    pub ci: Option<(f64, f64)>,
    /// Welch's test (`None` when undefined: fewer than 2 values, or no variance).
    pub welch: Option<Welch>,
}

/// Comparisons of every non-baseline column with `baseline` on every dataset both cover.
pub fn significance(set: &ResultSet, baseline: &str, o: &ReportOptions) -> Vec<Comparison> {
    let mut out = Vec::new();
    for (i, d) in set.datasets.iter().enumerate() {
        let b = set.returns(d, baseline);
        if b.is_empty() {
            continue;
        }
        for (j, c) in set.columns.iter().enumerate() {
            if c.label == baseline {
                continue;
            }
            let a = set.returns(d, &c.label);
            if a.is_empty() {
                continue;
            }
            // A distinct bootstrap stream per cell, reproducible from the report seed.
            let seed = o.seed.wrapping_add(((i as u64) << 32) | j as u64);
            out.push(Comparison {
                dataset: d.clone(),
                decoder: c.label.clone(),
                n: a.len(),
                n_baseline: b.len(),
                diff: mean(&a) - mean(&b),
                ci: bootstrap_diff(&a, &b, o.bootstrap_samples, o.confidence, seed),
                welch: welch(&a, &b),
            });
        }
    }
    out
}

/// A decoder against the baseline over all datasets both cover: Table 1's average and
/// average-std rows side by side (the paper's headline claim: a higher average and a smaller
/// across-seed spread).
#[derive(Debug, Clone, PartialEq)]
pub struct AverageComparison {
    /// Decoder variant compared.
    pub decoder: String,
    /// Datasets averaged over.
    pub datasets: usize,
    /// Average over datasets of the mean returns, decoder then baseline.
    pub average: (f64, f64),
    /// Stratified bootstrap interval of `average.0 - average.1`.
    pub ci: Option<(f64, f64)>,
    /// Average over datasets of the across-seed stds, decoder then baseline.
    pub average_std: (f64, f64),
}

/// Averages over the datasets where both the decoder and the baseline have records.
pub fn average_comparisons(
    set: &ResultSet,
    baseline: &str,
    o: &ReportOptions,
) -> Vec<AverageComparison> {
    let mut out = Vec::new();
    for (j, c) in set.columns.iter().enumerate() {
        if c.label == baseline {
            continue;
        }
        let pairs: Vec<(Vec<f64>, Vec<f64>)> = set
            .datasets
            .iter()
            .map(|d| (set.returns(d, &c.label), set.returns(d, baseline)))
            .filter(|(a, b)| !a.is_empty() && !b.is_empty())
            .collect();
        if pairs.is_empty() {
            continue;
        }
        let strata: Vec<(&[f64], &[f64])> = pairs
            .iter()
            .map(|(a, b)| (a.as_slice(), b.as_slice()))
            .collect();
        let avg = |f: fn(&[f64]) -> f64, side: usize| {
            mean(
                &pairs
                    .iter()
                    .map(|p| f(if side == 0 { &p.0 } else { &p.1 }))
                    .collect::<Vec<f64>>(),
            )
        };
        out.push(AverageComparison {
            decoder: c.label.clone(),
            datasets: pairs.len(),
            average: (avg(mean, 0), avg(mean, 1)),
            ci: bootstrap_avg_diff(
                &strata,
                o.bootstrap_samples,
                o.confidence,
                o.seed.wrapping_add(u64::MAX / 2 + j as u64),
            ),
            average_std: (avg(std, 0), avg(std, 1)),
        });
    }
    out
}

/// Markdown of the across-dataset comparison.
pub fn average_markdown(cmp: &[AverageComparison], baseline: &str, o: &ReportOptions) -> String {
    let pct = o.confidence * 100.0;
    let mut s = format!(
        "\n## Across datasets\n\nAverage of the per-dataset means against `{baseline}` ({pct:.0}% interval from a \
         bootstrap stratified by dataset), and the average across-seed std.\n\n\
         | decoder | datasets | average | baseline | diff | {pct:.0}% CI | average std | baseline std | std change |\n\
         |---|---|---|---|---|---|---|---|---|\n"
    );
    for c in cmp {
        let ci =
            c.ci.map_or("–".into(), |(l, h)| format!("[{l:.2}, {h:.2}]"));
        let change = if c.average_std.1 > 0.0 {
            format!("{:+.0}%", 100.0 * (c.average_std.0 / c.average_std.1 - 1.0))
        } else {
            "–".into()
        };
        s.push_str(&format!(
            "| {} | {} | {:.1} | {:.1} | {:+.2} | {ci} | {:.1} | {:.1} | {change} |\n",
            c.decoder,
            c.datasets,
            c.average.0,
            c.average.1,
            c.average.0 - c.average.1,
            c.average_std.0,
            c.average_std.1
        ));
    }
    s
}

/// Markdown table of the comparisons.
pub fn markdown(cmp: &[Comparison], baseline: &str, o: &ReportOptions) -> String {
    let pct = o.confidence * 100.0;
    let mut s = format!(
        "Against baseline `{baseline}`: difference of mean normalised return, {pct:.0}% percentile bootstrap \
         interval ({} resamples, seed {}), Welch's t-test (two-sided).\n\n",
        o.bootstrap_samples, o.seed
    );
    s.push_str(&format!("| dataset | decoder | n | diff | {pct:.0}% CI | t | df | p |\n|---|---|---|---|---|---|---|---|\n"));
    for c in cmp {
        let ci =
            c.ci.map_or("–".into(), |(l, h)| format!("[{l:.2}, {h:.2}]"));
        let (t, df, p) = c.welch.map_or(("–".into(), "–".into(), "–".into()), |w| {
            (
                format!("{:.2}", w.t),
                format!("{:.1}", w.df),
                format!("{:.3}", w.p),
            )
        });
        s.push_str(&format!(
            "| {} | {} | {}/{} | {:+.2} | {ci} | {t} | {df} | {p} |\n",
            c.dataset, c.decoder, c.n, c.n_baseline, c.diff
        ));
    }
    s
}

/// CSV of the comparisons (empty fields where undefined).
pub fn csv(cmp: &[Comparison]) -> String {
    let mut s = String::from("dataset,decoder,n,n_baseline,diff,ci_low,ci_high,t,df,p\n");
    let f = |v: Option<f64>| v.map_or(String::new(), |x| x.to_string());
    for c in cmp {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{}\n",
            csv_field(&c.dataset),
            csv_field(&c.decoder),
            c.n,
            c.n_baseline,
            c.diff,
            f(c.ci.map(|x| x.0)),
            f(c.ci.map(|x| x.1)),
            f(c.welch.map(|w| w.t)),
            f(c.welch.map(|w| w.df)),
            f(c.welch.map(|w| w.p)),
        ));
    }
    s
}
