//! Typed errors of planning and of decoder configuration.

use tt_model::ModelError;

use crate::params::ParamError;

/// Why a plan could not be produced. Every variant names the planning step (`t` within the
/// horizon) or input concerned, so that a failure deep inside an episode can be traced.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// The model failed (bad token, NaN logits, runtime error) while the decoder was at `phase`
    /// of planning step `step`.
    #[error("planning step {step} ({phase}): model: {source}")]
    Model {
        /// Planning step (transition index within the horizon).
        step: usize,
        /// What the decoder was doing: "begin", "action", "reward", "value", "observation",
        /// "reorder".
        phase: &'static str,
        /// The model's error.
        #[source]
        source: ModelError,
    },
    /// A candidate's score is NaN or infinite (e.g. from NaN logits a model failed to reject).
    #[error("planning step {step}: candidate {candidate} has non-finite score {score}")]
    NonFiniteScore {
        /// Planning step.
        step: usize,
        /// Candidate index.
        candidate: usize,
        /// The score.
        score: f64,
    },
    /// Logits whose every entry is -inf after filtering: nothing can be sampled.
    #[error("planning step {step} ({phase}): row {row} has no token left after filtering")]
    EmptyDistribution {
        /// Planning step.
        step: usize,
        /// Which token was being sampled.
        phase: &'static str,
        /// Beam row.
        row: usize,
    },
    /// The portfolio step of PBS failed and the configured failure policy is to stop.
    #[error("planning step {step}: portfolio: {reason}")]
    Portfolio {
        /// Planning step.
        step: usize,
        /// What failed, with every backend tried.
        reason: String,
    },
    /// The prefix handed to the decoder is not context transitions followed by one observation.
    #[error("invalid prefix: {0}")]
    InvalidPrefix(String),
    /// A real observation, action or reward handed to the planner is unusable.
    #[error("invalid input to the planner: {0}")]
    InvalidInput(String),
    /// A decoder broke its own contract (e.g. pruned to an index that is not a candidate).
    #[error("decoder {decoder}: {reason}")]
    Contract {
        /// Decoder name.
        decoder: &'static str,
        /// What was wrong.
        reason: String,
    },
}

/// Why a decoder could not be resolved or built from its configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// The decoder kind is not registered.
    #[error("unknown decoder kind {name:?}; registered: {}", allowed.join(", "))]
    UnknownDecoder {
        /// The requested kind.
        name: String,
        /// The registered kinds.
        allowed: Vec<String>,
    },
    /// A parameter is unknown, of the wrong type or out of range.
    #[error("decoder {decoder:?}: {error}")]
    Param {
        /// Decoder kind.
        decoder: String,
        /// The field and why.
        error: ParamError,
    },
}
