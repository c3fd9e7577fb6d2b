//! Where each decoder's time goes and what its search looked like: mean seconds per planning
//! step by component, effective beam width, PBS's portfolio size and solver failures, and how
//! the model's predicted return of the executed plan compares with the return that followed.

use std::fmt::Write as _;

use super::ResultSet;
use crate::episode::Outcome;
use crate::record::EpisodeRecord;
use crate::stats::{mean, pearson};

/// Components in the order the tables show them (others follow, sorted).
const COMPONENTS: &[&str] = &["model", "scoring", "solver", "env", "other"];

/// Steps before a time limit whose realised return is cut by at most gamma^300 (< 5% at 0.99).
const TAIL: usize = 300;

/// One dataset x decoder variant.
#[derive(Debug, Clone, PartialEq)]
pub struct CostRow {
    /// Dataset label.
    pub dataset: String,
    /// Decoder variant label.
    pub variant: String,
    /// Episodes.
    pub episodes: usize,
    /// Mean seconds per planning step.
    pub step_s: f64,
    /// Mean seconds per step by component: model, scoring, solver, env and other first (those
    /// present), then the rest in name order.
    pub components: Vec<(String, f64)>,
    /// Mean effective beam width.
    pub effective_beam_width: Option<f64>,
    /// Mean portfolio effective size `1 / sum w^2` (PBS).
    pub portfolio_size: Option<f64>,
    /// Mean candidate mean and standard deviation of PBS's portfolio problems (their ratio is
    /// how strongly `delta` weighs risk against return).
    pub portfolio_mu_sigma: Option<(f64, f64)>,
    /// Solver failures over all episodes.
    pub solver_failures: u64,
    /// Model's predicted discounted return of the executed plan vs the realised discounted
    /// return-to-go: (mean predicted, mean realised, Pearson correlation, steps compared).
    pub prediction: Option<(f64, f64, f64, usize)>,
}

/// Computes one row per dataset and column with records.
pub fn cost_rows(set: &ResultSet) -> Vec<CostRow> {
    set.cells()
        .map(|(dataset, variant, recs)| row(dataset, variant, &recs))
        .collect()
}

fn row(dataset: &str, variant: &str, recs: &[&EpisodeRecord]) -> CostRow {
    let avg = |f: &dyn Fn(&EpisodeRecord) -> Option<f64>| {
        let v: Vec<f64> = recs.iter().filter_map(|r| f(r)).collect();
        (!v.is_empty()).then(|| mean(&v))
    };
    let mut names: Vec<String> = COMPONENTS.iter().map(|s| s.to_string()).collect();
    let mut rest: Vec<String> = recs
        .iter()
        .flat_map(|r| r.timing.components_mean_s.keys().cloned())
        .filter(|k| !names.contains(k))
        .collect();
    rest.sort();
    rest.dedup();
    names.extend(rest);
    let components = names
        .into_iter()
        .filter_map(|n| {
            let m = avg(&|r| r.timing.components_mean_s.get(&n).copied())?;
            Some((n, m))
        })
        .collect();
    CostRow {
        dataset: dataset.to_string(),
        variant: variant.to_string(),
        episodes: recs.len(),
        step_s: avg(&|r| Some(r.timing.step_mean_s)).unwrap_or(0.0),
        components,
        effective_beam_width: avg(&|r| r.diagnostics.mean_effective_beam_width),
        portfolio_size: avg(&|r| {
            r.diagnostics
                .extra
                .get("mean_portfolio_effective_size")
                .copied()
        }),
        portfolio_mu_sigma: avg(&|r| r.diagnostics.extra.get("mean_portfolio_mu").copied()).zip(
            avg(&|r| r.diagnostics.extra.get("mean_portfolio_sigma").copied()),
        ),
        solver_failures: recs.iter().map(|r| r.diagnostics.solver_failures).sum(),
        prediction: prediction(recs),
    }
}

/// Pairs (predicted, realised) over every step whose realised return-to-go is known to within
/// gamma^300: all steps of a terminated episode, all but the last 300 of a time-limited one.
fn prediction(recs: &[&EpisodeRecord]) -> Option<(f64, f64, f64, usize)> {
    let (mut p, mut g) = (Vec::new(), Vec::new());
    for r in recs {
        let (Some(pred), Some(rew)) = (r.series.get("predicted_return"), r.series.get("reward"))
        else {
            continue;
        };
        if pred.len() != rew.len() {
            continue;
        }
        let gamma = r
            .params
            .get("discount")
            .and_then(|v| v.as_float())
            .unwrap_or(0.99);
        let mut to_go = vec![0.0; rew.len()];
        let mut acc = 0.0;
        for t in (0..rew.len()).rev() {
            acc = rew[t] + gamma * acc;
            to_go[t] = acc;
        }
        let usable = match r.outcome {
            Outcome::TimeLimit => rew.len().saturating_sub(TAIL),
            _ => rew.len(),
        };
        p.extend_from_slice(&pred[..usable]);
        g.extend_from_slice(&to_go[..usable]);
    }
    if p.len() < 2 {
        return None;
    }
    let (mp, mg, corr) = (mean(&p), mean(&g), pearson(&p, &g));
    Some((mp, mg, corr, p.len()))
}

fn opt(x: Option<f64>, digits: usize) -> String {
    x.map_or_else(String::new, |v| format!("{v:.digits$}"))
}

/// The rows as a markdown table (seconds per step in milliseconds).
pub fn markdown(rows: &[CostRow]) -> String {
    let mut names: Vec<String> = Vec::new();
    for r in rows {
        for (n, _) in &r.components {
            if !names.contains(n) {
                names.push(n.clone());
            }
        }
    }
    let mut s = String::from(
        "Mean time per planning step (ms) by component, mean effective beam width (distinct \
         kept sequences), PBS's portfolio effective size (1 / sum w^2) and the mean mu and sigma of its \
         candidates, solver failures, and the \
         model's predicted discounted return of the executed plan against the realised \
         discounted return-to-go (steps whose return-to-go is cut by at most gamma^300).\n\n",
    );
    let _ = write!(s, "| dataset | decoder | n | step |");
    for n in &names {
        let _ = write!(s, " {n} |");
    }
    s.push_str(
        " eff. width | portfolio size | PBS mu | PBS sigma | solver failures | predicted | realised | corr |\n|",
    );
    for _ in 0..(4 + names.len() + 8) {
        s.push_str("---|");
    }
    s.push('\n');
    for r in rows {
        let _ = write!(
            s,
            "| {} | {} | {} | {:.1} |",
            r.dataset,
            r.variant,
            r.episodes,
            r.step_s * 1e3
        );
        for n in &names {
            let v = r
                .components
                .iter()
                .find(|(k, _)| k == n)
                .map(|(_, v)| v * 1e3);
            let _ = write!(s, " {} |", opt(v, 2));
        }
        let (pred, real, corr) = match r.prediction {
            Some((p, g, c, _)) => (format!("{p:.1}"), format!("{g:.1}"), opt(Some(c), 2)),
            None => Default::default(),
        };
        let (mu, sigma) = r.portfolio_mu_sigma.unzip();
        let _ = writeln!(
            s,
            " {} | {} | {} | {} | {} | {pred} | {real} | {corr} |",
            opt(r.effective_beam_width, 1),
            opt(r.portfolio_size, 1),
            opt(mu, 1),
            opt(sigma, 1),
            r.solver_failures
        );
    }
    s
}

/// The rows as long-form CSV: `dataset,decoder,n,quantity,value`.
pub fn csv(rows: &[CostRow]) -> String {
    let mut s = String::from("dataset,decoder,n,quantity,value\n");
    for r in rows {
        let mut put = |q: &str, v: f64| {
            let _ = writeln!(s, "{},{},{},{q},{v}", r.dataset, r.variant, r.episodes);
        };
        put("step_s", r.step_s);
        for (n, v) in &r.components {
            put(&format!("{n}_s"), *v);
        }
        if let Some(w) = r.effective_beam_width {
            put("effective_beam_width", w);
        }
        if let Some(p) = r.portfolio_size {
            put("portfolio_effective_size", p);
        }
        if let Some((mu, sigma)) = r.portfolio_mu_sigma {
            put("portfolio_mu", mu);
            put("portfolio_sigma", sigma);
        }
        put("solver_failures", r.solver_failures as f64);
        if let Some((p, g, c, n)) = r.prediction {
            put("predicted_return", p);
            put("realised_return_to_go", g);
            put("prediction_correlation", c);
            put("prediction_steps", n as f64);
        }
    }
    s
}
