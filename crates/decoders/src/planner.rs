//! The closed loop of TT's `plan.py`: keep the last `max_context_transitions` real transitions
//! (discretized as `[obs, act, reward, value placeholder]`), plan from context + current
//! observation at every step, execute the reconstructed first action.

use crate::decoder::Decoder;
use crate::diagnostics::PlanDiagnostics;
use crate::moments::ValueHeads;
use crate::{DecodeError, PlanRng};
use std::collections::VecDeque;
use tt_model::{Discretizer, Layout, ModelMetadata, SequenceModel, Token};

/// TT's value placeholder: the context's value slot holds this before discretizing, i.e. the
/// top bin (TT does not know the real return-to-go of past transitions).
pub const VALUE_PLACEHOLDER: f64 = 1e6;

/// Settings of the closed loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerConfig {
    /// Value written into the context's value slot (TT: 1e6).
    pub value_placeholder: f64,
    /// Calibration temperatures `(reward, value)` for decoders that use them (PBS).
    pub temperatures: (f64, f64),
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            value_placeholder: VALUE_PLACEHOLDER,
            temperatures: (1.0, 1.0),
        }
    }
}

impl PlannerConfig {
    /// TT's placeholder with the model's calibration temperatures.
    pub fn from_metadata(meta: &ModelMetadata) -> Self {
        Self {
            temperatures: (meta.temperature.reward, meta.temperature.value),
            ..Self::default()
        }
    }
}

/// A decoder driving a model in closed loop with an environment.
pub struct Planner<'m> {
    decoder: Box<dyn Decoder>,
    model: &'m mut dyn SequenceModel,
    discretizer: Discretizer,
    heads: ValueHeads,
    config: PlannerConfig,
    layout: Layout,
    context: VecDeque<Vec<Token>>,
    prefix: Vec<Token>,
}

impl std::fmt::Debug for Planner<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Planner")
            .field("decoder", &self.decoder)
            .field("config", &self.config)
            .field("context", &self.context.len())
            .finish()
    }
}

impl<'m> Planner<'m> {
    /// A planner; the discretizer must match the model's layout.
    pub fn new(
        decoder: Box<dyn Decoder>,
        model: &'m mut dyn SequenceModel,
        discretizer: Discretizer,
        config: PlannerConfig,
    ) -> Result<Self, DecodeError> {
        let layout = model.layout();
        if discretizer.dims() != layout.transition_dim()
            || discretizer.vocab_size() != layout.vocab_size
        {
            return Err(DecodeError::InvalidInput(format!(
                "discretizer has {} dims x {} bins, the model {} x {}",
                discretizer.dims(),
                discretizer.vocab_size(),
                layout.transition_dim(),
                layout.vocab_size
            )));
        }
        let edges = |dim| {
            discretizer
                .edges(dim)
                .map_err(|e| DecodeError::InvalidInput(e.to_string()))
        };
        let (tr, tv) = config.temperatures;
        let heads =
            ValueHeads::from_edges(edges(layout.reward_index())?, edges(layout.value_index())?)
                .with_temperatures(tr, tv)
                .ok_or_else(|| {
                    DecodeError::InvalidInput(format!(
                        "temperatures ({tr}, {tv}) must be finite and > 0"
                    ))
                })?;
        Ok(Self {
            decoder,
            model,
            discretizer,
            heads,
            config,
            layout,
            context: VecDeque::new(),
            prefix: Vec::new(),
        })
    }

    /// Forgets the context (start of an episode).
    pub fn reset(&mut self) {
        self.context.clear();
        self.prefix.clear();
    }

    /// The decoder.
    pub fn decoder(&self) -> &dyn Decoder {
        &*self.decoder
    }

    /// The prefix of the last [`act`](Self::act): context tokens then the observation's.
    pub fn last_prefix(&self) -> &[Token] {
        &self.prefix
    }

    /// Number of real transitions in the context.
    pub fn context_len(&self) -> usize {
        self.context.len()
    }

    /// Plans from the context and `obs` and returns the plan's first action (bin midpoints).
    pub fn act(
        &mut self,
        obs: &[f64],
        rng: &mut PlanRng,
    ) -> Result<(Vec<f64>, PlanDiagnostics), DecodeError> {
        let k = self.layout.observation_dim;
        check("observation", obs, k)?;
        self.prefix.clear();
        for t in &self.context {
            self.prefix.extend_from_slice(t);
        }
        for (dim, x) in obs.iter().enumerate() {
            self.prefix.push(self.token(dim, *x)?);
        }
        let (plan, diag) = self
            .decoder
            .plan(&mut *self.model, &self.heads, &self.prefix, rng)?;
        let action = plan
            .action_tokens(self.layout, 0)
            .iter()
            .enumerate()
            .map(|(j, t)| {
                self.discretizer
                    .reconstruct(k + j, *t as usize)
                    .map_err(|e| DecodeError::InvalidInput(format!("plan action {j}: {e}")))
            })
            .collect::<Result<Vec<f64>, _>>()?;
        Ok((action, diag))
    }

    /// Appends the real transition `(obs, action, reward)` (obs: where the action was taken)
    /// to the context, keeping the last `max_context_transitions`.
    pub fn observe(&mut self, obs: &[f64], action: &[f64], reward: f64) -> Result<(), DecodeError> {
        check("observation", obs, self.layout.observation_dim)?;
        check("action", action, self.layout.action_dim)?;
        check("reward", &[reward], 1)?;
        let tail = [reward, self.config.value_placeholder];
        let values = obs.iter().chain(action).chain(tail.iter());
        let transition = values
            .enumerate()
            .map(|(dim, x)| self.token(dim, *x))
            .collect::<Result<Vec<Token>, _>>()?;
        self.context.push_back(transition);
        while self.context.len() > self.decoder.config().max_context_transitions {
            self.context.pop_front();
        }
        Ok(())
    }

    fn token(&self, dim: usize, x: f64) -> Result<Token, DecodeError> {
        self.discretizer
            .discretize(dim, x)
            .map(|t| t as Token)
            .map_err(|e| DecodeError::InvalidInput(format!("dimension {dim}: {e}")))
    }
}

fn check(what: &str, xs: &[f64], len: usize) -> Result<(), DecodeError> {
    if xs.len() != len {
        return Err(DecodeError::InvalidInput(format!(
            "{what} has {} entries, expected {len}",
            xs.len()
        )));
    }
    if let Some(i) = xs.iter().position(|x| !x.is_finite()) {
        return Err(DecodeError::InvalidInput(format!(
            "{what}[{i}] = {} is not finite",
            xs[i]
        )));
    }
    Ok(())
}
