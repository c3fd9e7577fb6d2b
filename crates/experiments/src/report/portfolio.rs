//! What decided PBS's weights, per dataset x decoder variant: the spreads across candidates of
//! the return estimate mu and of the variance sigma^2 (only differences between candidates
//! matter on the simplex: adding a constant to every mu leaves the solution unchanged), the
//! risk term's spread `delta * sd(sigma^2)` to set against `sd(mu)`, the predicted return the
//! portfolio gives up against its best candidate, how mu and sigma correlate across
//! candidates, and what the `select` rule gave up against
//! the best final beam. Built from the records' `mean_portfolio_*` diagnostics and the
//! `predicted_return` / `best_predicted_return` series.

use std::fmt::Write as _;

use super::ResultSet;
use crate::record::EpisodeRecord;
use crate::stats::mean;

/// One dataset x decoder variant with portfolio diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct PortfolioRow {
    /// Dataset label.
    pub dataset: String,
    /// Decoder variant label.
    pub variant: String,
    /// Episodes with portfolio spreads.
    pub episodes: usize,
    /// Risk aversion `delta` of the records (None when they disagree or do not state it).
    pub delta: Option<f64>,
    /// Mean across-candidate std of mu.
    pub mu_spread: f64,
    /// Mean across-candidate std of sigma^2.
    pub variance_spread: f64,
    /// Mean `max mu - w'mu`.
    pub mu_shortfall: f64,
    /// Mean across-candidate correlation of mu and sigma, when recorded.
    pub mu_sigma_corr: Option<f64>,
    /// Mean predicted return of the executed plan and of the best final beam, when recorded.
    pub executed_best: Option<(f64, f64)>,
}

impl PortfolioRow {
    /// `delta * sd(sigma^2)`: the risk term's spread, in mu's units.
    pub fn risk_spread(&self) -> Option<f64> {
        self.delta.map(|d| d * self.variance_spread)
    }
}

/// One row per dataset and column whose records carry portfolio spreads.
pub fn portfolio_rows(set: &ResultSet) -> Vec<PortfolioRow> {
    set.cells()
        .filter_map(|(dataset, variant, recs)| {
            let with: Vec<&EpisodeRecord> = recs
                .into_iter()
                .filter(|r| r.diagnostics.extra.contains_key("mean_portfolio_mu_spread"))
                .collect();
            row(dataset, variant, &with)
        })
        .collect()
}

fn row(dataset: &str, variant: &str, recs: &[&EpisodeRecord]) -> Option<PortfolioRow> {
    if recs.is_empty() {
        return None;
    }
    let avg = |key: &str| {
        let v: Vec<f64> = recs
            .iter()
            .filter_map(|r| r.diagnostics.extra.get(key).copied())
            .collect();
        mean(&v)
    };
    let deltas: Vec<Option<f64>> = recs
        .iter()
        .map(|r| r.params.get("delta").and_then(|v| v.as_float()))
        .collect();
    let delta = match deltas.first() {
        Some(Some(d)) if deltas.iter().all(|x| *x == Some(*d)) => Some(*d),
        _ => None,
    };
    let series_mean = |key: &str| {
        let v: Vec<f64> = recs
            .iter()
            .filter_map(|r| r.series.get(key))
            .flatten()
            .copied()
            .collect();
        (!v.is_empty()).then(|| mean(&v))
    };
    Some(PortfolioRow {
        dataset: dataset.to_string(),
        variant: variant.to_string(),
        episodes: recs.len(),
        delta,
        mu_spread: avg("mean_portfolio_mu_spread"),
        variance_spread: avg("mean_portfolio_variance_spread"),
        mu_shortfall: avg("mean_portfolio_mu_shortfall"),
        mu_sigma_corr: {
            let v: Vec<f64> = recs
                .iter()
                .filter_map(|r| {
                    r.diagnostics
                        .extra
                        .get("mean_portfolio_mu_sigma_corr")
                        .copied()
                })
                .collect();
            (!v.is_empty()).then(|| mean(&v))
        },
        executed_best: series_mean("predicted_return").zip(series_mean("best_predicted_return")),
    })
}

fn opt(x: Option<f64>, digits: usize) -> String {
    x.map_or_else(String::new, |v| format!("{v:.digits$}"))
}

/// The rows as a markdown table (empty string when no record carries portfolio spreads).
pub fn markdown(rows: &[PortfolioRow]) -> String {
    if rows.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        "What decided PBS's weights, averaged over planning steps and episodes: the \
         across-candidate std of mu and of sigma^2, the risk term's spread delta * sd(sigma^2) \
         (set it against sd(mu): only differences between candidates move the weights), the \
         predicted return the portfolio gives up against its best candidate (max mu - w'mu), \
         the across-candidate correlation of mu and sigma (near 1: the model is surest of its \
         worst plans, so risk aversion moves weight to them), and the model's predicted return of the executed plan against the best final beam's.\n\n\
         | dataset | decoder | n | delta | sd(mu) | sd(sigma^2) | delta sd(sigma^2) | \
         max mu - w'mu | corr(mu, sigma) | executed | best final |\n\
         |---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let (exec, best) = r.executed_best.unzip();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.1} | {:.0} | {} | {:.1} | {} | {} | {} |",
            r.dataset,
            r.variant,
            r.episodes,
            opt(r.delta, 2),
            r.mu_spread,
            r.variance_spread,
            opt(r.risk_spread(), 1),
            r.mu_shortfall,
            opt(r.mu_sigma_corr, 2),
            opt(exec, 1),
            opt(best, 1),
        );
    }
    s
}

/// The rows as long-form CSV: `dataset,decoder,n,quantity,value`.
pub fn csv(rows: &[PortfolioRow]) -> String {
    let mut s = String::from("dataset,decoder,n,quantity,value\n");
    for r in rows {
        let mut put = |q: &str, v: f64| {
            let _ = writeln!(s, "{},{},{},{q},{v}", r.dataset, r.variant, r.episodes);
        };
        if let Some(d) = r.delta {
            put("delta", d);
        }
        put("mu_spread", r.mu_spread);
        put("variance_spread", r.variance_spread);
        if let Some(x) = r.risk_spread() {
            put("risk_spread", x);
        }
        put("mu_shortfall", r.mu_shortfall);
        if let Some(c) = r.mu_sigma_corr {
            put("mu_sigma_corr", c);
        }
        if let Some((e, b)) = r.executed_best {
            put("executed_predicted_return", e);
            put("best_final_predicted_return", b);
        }
    }
    s
}
