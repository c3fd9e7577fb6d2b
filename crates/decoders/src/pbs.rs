//! `pbs`: Portfolio Beam Search (Elbaz & Salzman 2025). Score = portfolio weights of the
//! mean-variance problem over the candidates; prune = sample `beam_width` candidates with
//! replacement in proportion to the weights.
//!
//! Per candidate `n` at step `t` (moments from the calibrated softmax, stop column dropped
//! without renormalising):
//! `mu_n = sum_{i<=t} g^i E[r_i] + g^{t+1} E[R_t]` and
//! `sigma_n^2 = sum_{i<=t} g^{-2i} Var[r_i] + g^{-2(t+1)} Var[R_t]` (deliberately scaled up
//! with the horizon, paper Eq. 6). The covariance is `U S U` with `U = diag(sigma)` and `S`
//! the simple matching coefficient of the candidates' **generated** tokens (not the shared
//! context: the prefix would add the same count to every pair and push `S` towards all-ones),
//! kept incrementally by a [`SimilarityTracker`]. The problem solved is
//! `min delta w'Sigma w + alpha w'w - mu'w` on the simplex (see `docs/method.md` on the sign).
//!
//! Solver failures follow an explicit policy: try each of `retry_backends` in turn, then
//! either fall back to TT's top-b prune for that step (`on_failure = "top_b"`) or stop with an
//! error (`"error"`). Every failure is recorded in the step's diagnostics and logged.

use crate::backends::BackendSpec;
use crate::config::{non_negative, TtSearchParams};
use crate::decoder::{argmax_by, top_k_indices, Candidates, Decoder, FinalBeams, SearchConfig};
use crate::diagnostics::{Recovery, SolveFailure, SolveReport, SolverEvent, StepDiagnostics};
use crate::moments::ValueHeads;
use crate::params::{Extension, ParamError};
use crate::{DecodeError, PlanRng, Registry};
use portfolio::{PortfolioProblem, QpBackend, SimilarityTracker};
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What to do when every configured backend failed at a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailurePolicy {
    /// Prune this step by TT's top-b on the (calibrated) return; recorded.
    TopB,
    /// Stop planning with [`DecodeError::Portfolio`].
    Error,
}

/// Which final beam supplies the executed plan (the paper does not say; an ablation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Select {
    /// Largest final portfolio weight (largest mean if the last step fell back to top-b).
    MaxWeight,
    /// Largest mean return (TT's rule).
    MaxMean,
    /// Largest `mu - delta * sigma^2`.
    MaxUtility,
}

/// The parameters PBS adds to TT's. Defaults: the paper's `delta = 1`, `alpha = 0.1`, the
/// native QP backend, retry with OSQP, then top-b; `select = "max_weight"`; calibrated.
/// Backends are named through the [`Registry`] (a user's registered backend too).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PbsParams {
    /// Risk aversion `delta >= 0`.
    pub delta: f64,
    /// L2 weight `alpha >= 0` (spreads the weights).
    pub alpha: f64,
    /// Backend solving each step.
    pub backend: BackendSpec,
    /// Backends tried in order when the previous one failed.
    pub retry_backends: Vec<BackendSpec>,
    /// What to do when all backends failed.
    pub on_failure: FailurePolicy,
    /// Which final beam supplies the plan.
    pub select: Select,
    /// Divide reward/value logits by the model's calibration temperatures for the moments.
    pub calibrated: bool,
}

impl Default for PbsParams {
    fn default() -> Self {
        Self {
            delta: 1.0,
            alpha: 0.1,
            backend: BackendSpec::named("native"),
            retry_backends: vec![BackendSpec::named("osqp")],
            on_failure: FailurePolicy::TopB,
            select: Select::MaxWeight,
            calibrated: true,
        }
    }
}

impl PbsParams {
    /// `delta` and `alpha` finite and `>= 0`.
    fn check_weights(&self) -> Result<(), ParamError> {
        non_negative("delta", self.delta)?;
        non_negative("alpha", self.alpha)
    }

    /// The backend chain, `backend` then `retry_backends`, each with the config path that
    /// names it.
    fn chain(&self) -> impl Iterator<Item = (String, &BackendSpec)> {
        std::iter::once(("backend".to_string(), &self.backend)).chain(
            self.retry_backends
                .iter()
                .enumerate()
                .map(|(i, b)| (format!("retry_backends[{i}]"), b)),
        )
    }
}

impl Extension for PbsParams {
    /// Checks `delta` and `alpha` and resolves every backend's parameters through `registry`.
    fn resolve(mut self, _: &TtSearchParams, registry: &Registry) -> Result<Self, ParamError> {
        self.check_weights()?;
        let resolved = self
            .chain()
            .map(|(path, spec)| registry.resolve_backend(spec).map_err(|e| e.under(&path)))
            .collect::<Result<Vec<_>, _>>()?;
        let mut resolved = resolved.into_iter();
        self.backend = resolved.next().expect("the chain starts with `backend`");
        self.retry_backends = resolved.collect();
        Ok(self)
    }
}

/// What the last scored step left for `select`.
#[derive(Debug, Clone, Default)]
struct LastStep {
    weights: Option<Vec<f64>>,
    mu: Vec<f64>,
    variance: Vec<f64>,
}

/// Portfolio Beam Search.
pub struct Pbs {
    config: SearchConfig,
    params: PbsParams,
    backends: Vec<Box<dyn QpBackend>>,
    tracker: SimilarityTracker,
    /// The similarity matrix's buffer, handed to each step's problem and taken back after
    /// the solve, so a step does not allocate (and fault in) N x N floats.
    similarity: ndarray::Array2<f64>,
    last: LastStep,
}

impl std::fmt::Debug for Pbs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pbs")
            .field("config", &self.config)
            .field("params", &self.params)
            .finish()
    }
}

impl Pbs {
    /// PBS with its backends built by `registry` (`params.backend`, then
    /// `params.retry_backends`); `Err` names a field out of range or an unknown backend.
    pub fn new(
        search: &TtSearchParams,
        params: &PbsParams,
        registry: &Registry,
    ) -> Result<Self, ParamError> {
        let backends = params
            .chain()
            .map(|(path, spec)| registry.build_backend(spec).map_err(|e| e.under(&path)))
            .collect::<Result<Vec<_>, _>>()?;
        Self::with_backends(search, params, backends)
    }

    /// PBS with an explicit backend chain (tried in order), e.g. a custom [`QpBackend`];
    /// `params.backend` and `params.retry_backends` are then ignored.
    pub fn with_backends(
        search: &TtSearchParams,
        params: &PbsParams,
        backends: Vec<Box<dyn QpBackend>>,
    ) -> Result<Self, ParamError> {
        let config = search.search_config()?;
        params.check_weights()?;
        if backends.is_empty() {
            return Err(ParamError::field(
                "backend",
                "at least one backend is needed",
            ));
        }
        Ok(Self {
            config,
            params: params.clone(),
            backends,
            tracker: SimilarityTracker::new(1),
            similarity: ndarray::Array2::default((0, 0)),
            last: LastStep::default(),
        })
    }

    /// The PBS-specific parameters.
    pub fn params(&self) -> &PbsParams {
        &self.params
    }

    /// Tries every backend in order, recording each failure with what follows it; `None` when
    /// all failed.
    fn solve(
        &self,
        problem: &PortfolioProblem,
        diag: &mut StepDiagnostics,
    ) -> Option<portfolio::Portfolio> {
        for (i, backend) in self.backends.iter().enumerate() {
            let start = Instant::now();
            let result = backend.solve(problem);
            diag.solver_time += start.elapsed().as_secs_f64();
            let failure = match result {
                Ok(p) if p.weights.iter().all(|w| w.is_finite() && *w >= 0.0) => {
                    diag.solve = Some(SolveReport {
                        backend: backend.name().to_string(),
                        status: p.status,
                        iterations: p.iterations,
                        solve_time: p.solve_time.as_secs_f64(),
                    });
                    return Some(p);
                }
                Ok(_) => SolveFailure::InvalidWeights,
                Err(e) => SolveFailure::from(&e),
            };
            let recovery = match (self.backends.get(i + 1), self.params.on_failure) {
                (Some(next), _) => Recovery::Retry {
                    backend: next.name().to_string(),
                },
                (None, FailurePolicy::TopB) => Recovery::Fallback {
                    rule: "top_b".to_string(),
                },
                (None, FailurePolicy::Error) => Recovery::Stop,
            };
            tracing::warn!(step = diag.step, backend = backend.name(), %failure, %recovery, "portfolio solve failed");
            diag.solver_events.push(SolverEvent {
                backend: backend.name().to_string(),
                failure,
                recovery,
            });
        }
        None
    }
}

impl Decoder for Pbs {
    fn name(&self) -> &'static str {
        "pbs"
    }

    fn config(&self) -> &SearchConfig {
        &self.config
    }

    fn moment_temperatures(&self, heads: &ValueHeads) -> (f64, f64) {
        if self.params.calibrated {
            heads.temperatures()
        } else {
            (1.0, 1.0)
        }
    }

    fn begin(&mut self, beams: usize) -> Result<(), DecodeError> {
        self.tracker = SimilarityTracker::new(beams);
        self.last = LastStep::default();
        Ok(())
    }

    fn score(
        &mut self,
        c: &Candidates<'_>,
        _: &mut PlanRng,
        diag: &mut StepDiagnostics,
    ) -> Result<Vec<f64>, DecodeError> {
        let n = c.len();
        let blocks: Vec<&[u32]> = (0..n).map(|i| c.new_tokens_of(i)).collect();
        self.tracker
            .extend(c.parents, &blocks)
            .map_err(|e| DecodeError::Portfolio {
                step: c.step,
                reason: format!("similarity update: {e}"),
            })?;
        let inv_g2 = 1.0 / (c.config.discount * c.config.discount);
        let mut scale = vec![1.0; c.discounts.len()];
        for i in 1..scale.len() {
            scale[i] = scale[i - 1] * inv_g2;
        }
        let variance: Vec<f64> = c
            .variances
            .outer_iter()
            .map(|r| r.iter().zip(&scale).map(|(v, s)| v * s).sum())
            .collect();
        let sigma: Vec<f64> = variance.iter().map(|v| v.max(0.0).sqrt()).collect();
        let mu = c.returns.to_vec();
        let problem = PortfolioProblem::from_tracker(
            mu.clone(),
            sigma.clone(),
            &self.tracker,
            std::mem::take(&mut self.similarity),
            self.params.delta,
            self.params.alpha,
        )
        .map_err(|e| DecodeError::Portfolio {
            step: c.step,
            reason: format!("problem: {e}"),
        })?;
        let solved = self.solve(&problem, diag);
        self.similarity = problem.into_similarity();
        self.last = LastStep {
            weights: solved.as_ref().map(|p| p.weights.clone()),
            mu,
            variance,
        };
        if let Some(p) = &solved {
            // RUST_LOG=decoders::pbs=debug shows every portfolio PBS solved.
            tracing::debug!(
                step = c.step,
                mu = ?self.last.mu,
                sigma = ?sigma,
                weights = ?p.weights,
                parents = ?c.parents,
                "portfolio"
            );
        }
        match solved {
            Some(p) => {
                portfolio_metrics(&p.weights, &self.last.mu, &sigma, diag);
                Ok(p.weights)
            }
            None if self.params.on_failure == FailurePolicy::TopB => Ok(c.returns.to_vec()),
            None => Err(DecodeError::Portfolio {
                step: c.step,
                reason: diag
                    .solver_events
                    .iter()
                    .map(|e| format!("{}: {}", e.backend, e.failure))
                    .collect::<Vec<_>>()
                    .join("; "),
            }),
        }
    }

    fn prune(
        &mut self,
        c: &Candidates<'_>,
        scores: &[f64],
        rng: &mut PlanRng,
        _: &mut StepDiagnostics,
    ) -> Result<Vec<usize>, DecodeError> {
        let b = self.config.beam_width;
        let kept = match &self.last.weights {
            Some(w) => sample_with_replacement(w, b, rng),
            None => top_k_indices(scores, b),
        };
        self.tracker
            .reorder(&kept)
            .map_err(|e| DecodeError::Portfolio {
                step: c.step,
                reason: format!("similarity reorder: {e}"),
            })?;
        Ok(kept)
    }

    fn select(&self, beams: &FinalBeams<'_>) -> usize {
        let last = &self.last;
        match (self.params.select, &last.weights) {
            (Select::MaxWeight, Some(w)) => argmax_by(beams.kept, |c| w[c]),
            (Select::MaxUtility, _) => argmax_by(beams.kept, |c| {
                last.mu[c] - self.params.delta * last.variance[c]
            }),
            _ => argmax_by(beams.kept, |c| last.mu[c]),
        }
    }
}

/// PBS's metrics of one solved portfolio, reported through [`StepDiagnostics::metric`] (the
/// runner averages them over the plan's steps, then over the episode as `mean_<name>`):
/// - `portfolio_effective_size`: `1 / sum w^2`, the number of candidates the weights spread
///   over;
/// - `portfolio_mu`, `portfolio_sigma`: the scale of the problem, the mean candidate `mu` and
///   `sigma`;
/// - `portfolio_mu_spread`, `portfolio_variance_spread`: the population standard deviations
///   across candidates of `mu` and of `sigma^2`. Only differences between candidates matter on
///   the simplex (adding a constant to every `mu` leaves the solution unchanged), so these, not
///   the levels, say whether the return or the risk term decides;
/// - `portfolio_mu_shortfall`: `max mu - w'mu`, the predicted return given up for less risk;
/// - `portfolio_mu_sigma_corr`: Pearson's correlation of `mu` and `sigma` across candidates
///   (when the model is surest of its worst plans, corr near 1, any risk aversion moves weight
///   to them); skipped where undefined (all `mu` or all `sigma` equal).
pub fn portfolio_metrics(weights: &[f64], mu: &[f64], sigma: &[f64], diag: &mut StepDiagnostics) {
    use statrs::statistics::Statistics;
    let size = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
    if size.is_finite() {
        diag.metric("portfolio_effective_size", size);
    }
    if mu.is_empty() {
        return;
    }
    let variance: Vec<f64> = sigma.iter().map(|s| s * s).collect();
    diag.metric("portfolio_mu", mu.mean());
    diag.metric("portfolio_sigma", sigma.mean());
    diag.metric("portfolio_mu_spread", mu.population_std_dev());
    diag.metric("portfolio_variance_spread", variance.population_std_dev());
    let best = mu.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let held: f64 = weights.iter().zip(mu).map(|(w, m)| w * m).sum();
    diag.metric("portfolio_mu_shortfall", best - held);
    let corr =
        mu.population_covariance(sigma) / (mu.population_std_dev() * sigma.population_std_dev());
    if corr.is_finite() {
        diag.metric("portfolio_mu_sigma_corr", corr);
    }
}

/// Draws `b` indices with replacement, index `i` with probability `weights[i] / sum`, sorted
/// ascending (so duplicates are adjacent). Zero-weight indices are never drawn.
pub fn sample_with_replacement(weights: &[f64], b: usize, rng: &mut PlanRng) -> Vec<usize> {
    let mut cum = Vec::with_capacity(weights.len());
    let mut total = 0.0;
    for w in weights {
        total += w.max(0.0);
        cum.push(total);
    }
    let last = weights.iter().rposition(|w| *w > 0.0).unwrap_or(0);
    let mut out: Vec<usize> = (0..b)
        .map(|_| {
            let u = rng.random::<f64>() * total;
            cum.partition_point(|x| *x <= u).min(last)
        })
        .collect();
    out.sort_unstable();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn portfolio_metrics_by_hand() {
        // Hand-computed: mu (1, 3), sigma (1, 2) -> mu std 1, sigma^2 (1, 4) std 1.5; weights
        // (0.5, 0.5): effective size 2, they hold 2 of the best 3 (shortfall 1); two points
        // always lie on a line, mu rises with sigma: correlation 1.
        let mut d = StepDiagnostics::default();
        portfolio_metrics(&[0.5, 0.5], &[1.0, 3.0], &[1.0, 2.0], &mut d);
        let m = &d.metrics;
        assert_eq!(m["portfolio_effective_size"], 2.0);
        assert_eq!(m["portfolio_mu"], 2.0);
        assert_eq!(m["portfolio_sigma"], 1.5);
        assert!((m["portfolio_mu_spread"] - 1.0).abs() < 1e-12);
        assert!((m["portfolio_variance_spread"] - 1.5).abs() < 1e-12);
        assert_eq!(m["portfolio_mu_shortfall"], 1.0);
        assert!((m["portfolio_mu_sigma_corr"] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn an_undefined_correlation_is_not_reported() {
        // Every candidate predicts the same mu: the correlation is 0 / 0.
        let mut d = StepDiagnostics::default();
        portfolio_metrics(&[0.5, 0.5], &[2.0, 2.0], &[1.0, 2.0], &mut d);
        assert!(!d.metrics.contains_key("portfolio_mu_sigma_corr"));
        assert_eq!(d.metrics["portfolio_mu_spread"], 0.0);
    }
}
