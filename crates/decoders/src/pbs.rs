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
use crate::diagnostics::{PortfolioStep, SolverEvent, StepDiagnostics};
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
            last: LastStep::default(),
        })
    }

    /// The PBS-specific parameters.
    pub fn params(&self) -> &PbsParams {
        &self.params
    }

    /// Tries every backend in order; `Err` carries the failures when all failed.
    fn solve(
        &self,
        problem: &PortfolioProblem,
        diag: &mut StepDiagnostics,
    ) -> Option<portfolio::Portfolio> {
        for (i, backend) in self.backends.iter().enumerate() {
            let start = Instant::now();
            let result = backend.solve(problem);
            diag.solver_time += start.elapsed().as_secs_f64();
            let error = match result {
                Ok(p) if p.weights.iter().all(|w| w.is_finite() && *w >= 0.0) => return Some(p),
                Ok(_) => "returned non-finite or negative weights".to_string(),
                Err(e) => e.to_string(),
            };
            let action = match (self.backends.get(i + 1), self.params.on_failure) {
                (Some(next), _) => format!("retry with {}", next.name()),
                (None, FailurePolicy::TopB) => "fallback to top-b".to_string(),
                (None, FailurePolicy::Error) => "error".to_string(),
            };
            tracing::warn!(step = diag.step, backend = backend.name(), %error, %action, "portfolio solve failed");
            diag.solver_events.push(SolverEvent {
                backend: backend.name().to_string(),
                error,
                action,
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
        let problem = PortfolioProblem::new(
            mu.clone(),
            sigma.clone(),
            self.tracker.matrix(),
            self.params.delta,
            self.params.alpha,
        )
        .map_err(|e| DecodeError::Portfolio {
            step: c.step,
            reason: format!("problem: {e}"),
        })?;
        let solved = self.solve(&problem, diag);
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
                diag.portfolio = Some(PortfolioStep {
                    backend: self.backends[diag.solver_events.len()].name().to_string(),
                    status: format!("{:?}", p.status),
                    iterations: p.iterations,
                    solve_time: p.solve_time.as_secs_f64(),
                    weights: p.weights.clone(),
                    mu: self.last.mu.clone(),
                    sigma,
                });
                Ok(p.weights)
            }
            None if self.params.on_failure == FailurePolicy::TopB => Ok(c.returns.to_vec()),
            None => Err(DecodeError::Portfolio {
                step: c.step,
                reason: diag
                    .solver_events
                    .iter()
                    .map(|e| format!("{}: {}", e.backend, e.error))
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
