//! `sampling`: `samples` independent trajectories drawn by ancestral sampling of the action
//! tokens (optionally with temperature, TT's cdf filter, top-k, nucleus), all kept; the plan is
//! the one with the best return estimate.

use crate::config::{check_discount, none_or, parse, positive, value_err};
use crate::decoder::{Candidates, Decoder, SearchConfig};
use crate::diagnostics::StepDiagnostics;
use crate::filters::{FilterChain, Temperature, TopP};
use crate::{ConfigError, DecodeError, PlanRng};
use serde::{Deserialize, Serialize};

/// Parameters of the sampling decoder. Defaults: TT's horizon, context and discount; 256
/// samples (the candidates beam search scores per step at beam 128, n_expand 2); plain
/// ancestral sampling of actions; greedy observations (TT's `k_obs = 1`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplingParams {
    /// Planning horizon (transitions).
    pub horizon: usize,
    /// Number of independent trajectories.
    pub samples: usize,
    /// Temperature of the action logits.
    pub temperature: f64,
    /// TT cdf filter of action tokens (applied after the temperature).
    #[serde(deserialize_with = "none_or")]
    pub cdf: Option<f64>,
    /// Top-k of action tokens.
    #[serde(deserialize_with = "none_or")]
    pub top_k: Option<usize>,
    /// Nucleus mass of action tokens.
    #[serde(deserialize_with = "none_or")]
    pub top_p: Option<f64>,
    /// Top-k of observation tokens (1 = greedy).
    #[serde(deserialize_with = "none_or")]
    pub k_obs: Option<usize>,
    /// Context window in transitions.
    pub max_context_transitions: usize,
    /// Discount of the return estimate.
    pub discount: f64,
}

impl Default for SamplingParams {
    fn default() -> Self {
        Self {
            horizon: 15,
            samples: 256,
            temperature: 1.0,
            cdf: None,
            top_k: None,
            top_p: None,
            k_obs: Some(1),
            max_context_transitions: 5,
            discount: 0.99,
        }
    }
}

/// Independent sampling.
#[derive(Debug, Clone)]
pub struct Sampling {
    config: SearchConfig,
}

impl Sampling {
    /// The sampling decoder with validated parameters.
    pub fn new(p: &SamplingParams) -> Result<Self, ConfigError> {
        const NAME: &str = "sampling";
        positive(NAME, "horizon", p.horizon)?;
        positive(NAME, "samples", p.samples)?;
        positive(NAME, "max_context_transitions", p.max_context_transitions)?;
        check_discount(NAME, p.discount)?;
        let mut actions = FilterChain::new();
        if p.temperature != 1.0 {
            actions = actions.then(
                Temperature::new(p.temperature)
                    .ok_or_else(|| value_err(NAME, "temperature", "must be finite and > 0"))?,
            );
        }
        if let Some(c) = crate::config::cdf(NAME, "cdf", p.cdf)? {
            actions = actions.then(c);
        }
        if let Some(k) = crate::config::top_k(NAME, "top_k", p.top_k)? {
            actions = actions.then(k);
        }
        if let Some(q) = p.top_p {
            actions = actions
                .then(TopP::new(q).ok_or_else(|| value_err(NAME, "top_p", "must be in (0, 1]"))?);
        }
        Ok(Self {
            config: SearchConfig {
                horizon: p.horizon,
                beam_width: p.samples,
                n_expand: 1,
                max_context_transitions: p.max_context_transitions,
                discount: p.discount,
                action_filters: actions,
                observation_filters: FilterChain::tt(
                    crate::config::top_k(NAME, "k_obs", p.k_obs)?,
                    None,
                ),
            },
        })
    }
}

/// Registry constructor.
pub(crate) fn build(table: toml::Table) -> Result<Box<dyn Decoder>, ConfigError> {
    Ok(Box::new(Sampling::new(&parse("sampling", table)?)?))
}

impl Decoder for Sampling {
    fn name(&self) -> &'static str {
        "sampling"
    }

    fn config(&self) -> &SearchConfig {
        &self.config
    }

    fn score(
        &mut self,
        c: &Candidates<'_>,
        _: &mut StepDiagnostics,
    ) -> Result<Vec<f64>, DecodeError> {
        Ok(c.returns.to_vec())
    }

    /// Keeps every trajectory: they are independent samples, not a search tree.
    fn prune(
        &mut self,
        c: &Candidates<'_>,
        _: &[f64],
        _: &mut PlanRng,
        _: &mut StepDiagnostics,
    ) -> Result<Vec<usize>, DecodeError> {
        Ok((0..c.len()).collect())
    }
}
