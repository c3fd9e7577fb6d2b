use crate::Layout;
use ndarray::Array2;
use std::time::Duration;

/// A raw token: a bin index `0..V-1`, or `V` for stop.
pub type Token = u32;

/// Next-token logits for a batch of beams: shape `[rows, V + 1]`, raw (no temperature).
pub type Logits = Array2<f32>;

/// Errors of a sequence model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A token outside `0..=V`.
    #[error("token {token} at row {row} is out of range 0..={max}")]
    TokenOutOfRange {
        /// Row of the batch.
        row: usize,
        /// The offending token.
        token: Token,
        /// Largest valid token (the stop token).
        max: Token,
    },
    /// The model produced NaN or infinite logits.
    #[error("non-finite logits at row {row}, column {column}")]
    NonFiniteLogits {
        /// Row of the batch.
        row: usize,
        /// Column (token) of the first non-finite value.
        column: usize,
    },
    /// A call whose arguments do not fit the current decoding state.
    #[error("invalid call: {0}")]
    InvalidCall(String),
    /// The model files are missing, corrupt, or disagree with their metadata.
    #[error("model {path}: {reason}")]
    Load {
        /// The file concerned.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The inference runtime failed.
    #[error("runtime: {0}")]
    Runtime(String),
}

/// A batched autoregressive model over Trajectory Transformer tokens, holding the decoding
/// state (token history and KV cache) of a batch of beams.
///
/// Implementations must reproduce TT's context cropping exactly: every forward pass sees at
/// most `max_window` tokens; when a beam is longer, whole transitions are dropped from the
/// front so that the window starts at an `s^0` token. Logits must equal those of a plain
/// full-window forward pass over the cropped window.
pub trait SequenceModel {
    /// The token layout.
    fn layout(&self) -> Layout;

    /// Starts decoding `rows` beams that all begin with `prefix`, windows cropped to at most
    /// `max_window` tokens. Returns the next-token logits after the prefix, `[rows, V + 1]`.
    fn begin(
        &mut self,
        prefix: &[Token],
        rows: usize,
        max_window: usize,
    ) -> Result<Logits, ModelError>;

    /// Appends one token to every beam (`tokens.len() == rows`) and returns the next-token
    /// logits, `[rows, V + 1]`.
    fn step(&mut self, tokens: &[Token]) -> Result<Logits, ModelError>;

    /// Replaces the batch by the beams `parents[i]` (duplicates allowed; the batch size becomes
    /// `parents.len()`), e.g. after pruning or to expand each beam several times.
    fn reorder(&mut self, parents: &[usize]) -> Result<(), ModelError>;

    /// Appends `tokens` (one per beam) and then keeps the beams `parents` as [`reorder`] does,
    /// returning the logits of the kept beams only, `[parents.len(), V + 1]`. Same result as
    /// `step` then `reorder` (the default does exactly that); an implementation may skip the
    /// work for beams that are dropped, which halves a crop re-fill when a beam search prunes
    /// right after the step that crosses the crop boundary (TT prunes after the value token).
    ///
    /// [`reorder`]: SequenceModel::reorder
    fn step_and_reorder(
        &mut self,
        tokens: &[Token],
        parents: &[usize],
    ) -> Result<Logits, ModelError> {
        let rows = self.rows();
        if let Some(&p) = parents.iter().find(|&&p| p >= rows) {
            return Err(ModelError::InvalidCall(format!(
                "parent {p} is out of range (batch has {rows} rows)"
            )));
        }
        let logits = self.step(tokens)?;
        self.reorder(parents)?;
        Ok(logits.select(ndarray::Axis(0), parents))
    }

    /// Number of beams in the batch.
    fn rows(&self) -> usize;

    /// The full (uncropped) token history of beam `row`.
    fn history(&self, row: usize) -> &[Token];

    /// Cumulative work counters since the model was created or last reset, for diagnostics.
    /// Models that do not measure themselves report zeros.
    fn timings(&self) -> ModelTimings {
        ModelTimings::default()
    }
}

/// Where a model's time went: inside the inference runtime versus host-side bookkeeping (cache
/// copies, deduplication, logits extraction), and how much work the cache saved.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ModelTimings {
    /// Wall time inside the inference runtime.
    pub runtime: Duration,
    /// Wall time of `begin`/`step`/`reorder` outside the runtime.
    pub host: Duration,
    /// Part of `runtime` spent in full-window forward passes.
    pub prefill_time: Duration,
    /// Part of `runtime` spent in one-token cached steps.
    pub decode_time: Duration,
    /// Full-window forward passes run (each crop re-fill or `begin` runs at least one).
    pub prefill_runs: u64,
    /// One-token cached steps run.
    pub decode_runs: u64,
    /// Cache re-fills caused by TT's context cropping.
    pub refills: u64,
    /// Token positions computed by forward passes (rows x window length, summed).
    pub prefill_tokens: u64,
    /// Rows computed by cached steps (after deduplication), summed.
    pub decode_rows: u64,
    /// Part of `runtime` spent in multi-token cached passes (the extend graph).
    pub extend_time: Duration,
    /// Multi-token cached passes run.
    pub extend_runs: u64,
    /// Row-tokens computed by multi-token cached passes, summed.
    pub extend_tokens: u64,
    /// Positions attended by the row-tokens of multi-token cached passes, summed.
    pub extend_attended: u64,
    /// Cache positions that cached steps and multi-token passes had to read, summed over rows
    /// (a step at position `p` reads `p` slots; a multi-token pass reads them once for all its
    /// tokens): the cache traffic a floor on their cost counts.
    pub cache_positions_read: u64,
    /// Positions attended by the row-tokens of forward passes, summed (a row-token at window
    /// position `i` attends to `i + 1` positions): with `prefill_tokens`, what a FLOP count of
    /// the forward passes needs.
    pub prefill_attended: u64,
    /// Cache positions read by cached steps, summed (a row at position `p` attends to `p + 1`,
    /// its own included): the FLOPs of their attention and the bytes of cache they must read.
    pub decode_attended: u64,
    /// Rows requested by callers in `step`, summed (compare with `decode_rows` to see the
    /// saving of deduplication).
    pub requested_rows: u64,
}

impl ModelTimings {
    /// Total wall time (runtime + host).
    pub fn total(&self) -> Duration {
        self.runtime + self.host
    }
}
