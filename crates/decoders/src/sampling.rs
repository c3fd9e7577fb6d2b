//! `sampling`: `samples` independent trajectories drawn by ancestral sampling of the action
//! tokens (optionally with temperature, TT's cdf filter, top-k, nucleus), all kept; the plan is
//! the one with the best return estimate.

use crate::config::{check_discount, none_or, none_word, positive};
use crate::decoder::{Candidates, Decoder, SearchConfig};
use crate::diagnostics::StepDiagnostics;
use crate::filters::{FilterChain, Temperature, TopP};
use crate::params::{ParamError, Params};
use crate::{DecodeError, PlanRng, Registry};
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
    #[serde(deserialize_with = "none_or", serialize_with = "none_word")]
    pub cdf: Option<f64>,
    /// Top-k of action tokens.
    #[serde(deserialize_with = "none_or", serialize_with = "none_word")]
    pub top_k: Option<usize>,
    /// Nucleus mass of action tokens.
    #[serde(deserialize_with = "none_or", serialize_with = "none_word")]
    pub top_p: Option<f64>,
    /// Top-k of observation tokens (1 = greedy).
    #[serde(deserialize_with = "none_or", serialize_with = "none_word")]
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
    pub fn new(p: &SamplingParams) -> Result<Self, ParamError> {
        positive("horizon", p.horizon)?;
        positive("samples", p.samples)?;
        positive("max_context_transitions", p.max_context_transitions)?;
        check_discount(p.discount)?;
        let mut actions = FilterChain::new();
        if p.temperature != 1.0 {
            actions = actions.then(
                Temperature::new(p.temperature)
                    .ok_or_else(|| ParamError::field("temperature", "must be finite and > 0"))?,
            );
        }
        if let Some(c) = crate::config::cdf("cdf", p.cdf)? {
            actions = actions.then(c);
        }
        if let Some(k) = crate::config::top_k("top_k", p.top_k)? {
            actions = actions.then(k);
        }
        if let Some(q) = p.top_p {
            actions = actions
                .then(TopP::new(q).ok_or_else(|| ParamError::field("top_p", "must be in (0, 1]"))?);
        }
        Ok(Self {
            config: SearchConfig {
                horizon: p.horizon,
                beam_width: p.samples,
                n_expand: 1,
                max_context_transitions: p.max_context_transitions,
                discount: p.discount,
                action_filters: actions,
                observation_filters: FilterChain::tt(crate::config::top_k("k_obs", p.k_obs)?, None),
            },
        })
    }
}

impl Params for SamplingParams {
    fn resolve(self, _: &Registry) -> Result<Self, ParamError> {
        Sampling::new(&self)?;
        Ok(self)
    }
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
