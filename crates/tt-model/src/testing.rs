//! Deterministic test models whose next-token distributions are known in closed form.
//!
//! Decoders are verified against hand computations: a test writes the next-token logits as an
//! explicit function of the (cropped) window, so the expectation of every reward, the set of
//! tokens a filter keeps and the best plan can be worked out on paper and compared with what a
//! decoder returns. The model keeps each beam's full history and evaluates the logit function
//! on TT's cropped window, so cropping is honoured by construction (there is no cache to get
//! wrong), and it counts its calls so tests can check how a decoder drives it.
//!
//! [`RandomTtModel`] is the other kind: a randomly initialised TT exported to ONNX by the
//! project's exporter, for tests that need the real model path (ONNX Runtime, the KV cache).

pub mod hand;
mod random;

pub use random::{RandomTtModel, TestModelError};

use crate::{Layout, Logits, ModelError, SequenceModel, Token};
use ndarray::Array2;
use std::sync::Arc;

/// The closed-form next-token rule: given the cropped window (which always starts at an `s^0`
/// token) and the transition dimension of the token to predict, write `V + 1` logits into `out`.
pub type LogitFn = Arc<dyn Fn(&[Token], usize, &mut [f32]) + Send + Sync>;

/// How often each entry point of the model was called; lets tests check the decoding loop's
/// shape (for example one `step` per sampled token).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CallCounts {
    /// Calls to [`SequenceModel::begin`].
    pub begin: usize,
    /// Calls to [`SequenceModel::step`].
    pub step: usize,
    /// Calls to [`SequenceModel::reorder`].
    pub reorder: usize,
    /// Rows for which logits were computed, summed over all calls.
    pub rows_evaluated: usize,
}

/// A [`SequenceModel`] whose logits are an explicit function of the cropped window.
pub struct ClosedFormModel {
    layout: Layout,
    logits_of: LogitFn,
    histories: Vec<Vec<Token>>,
    max_window: usize,
    calls: CallCounts,
}

impl std::fmt::Debug for ClosedFormModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClosedFormModel")
            .field("layout", &self.layout)
            .field("rows", &self.histories.len())
            .field("max_window", &self.max_window)
            .field("calls", &self.calls)
            .finish()
    }
}

impl ClosedFormModel {
    /// A model with `layout` whose next-token logits are `logits_of(window, dim, out)`.
    pub fn new(layout: Layout, logits_of: LogitFn) -> Self {
        Self {
            layout,
            logits_of,
            histories: Vec::new(),
            max_window: usize::MAX,
            calls: CallCounts::default(),
        }
    }

    /// The calls made so far.
    pub fn calls(&self) -> CallCounts {
        self.calls
    }

    /// TT's cropped window of `history`: when longer than the window limit, drop the excess
    /// rounded up to whole transitions from the front.
    pub fn window<'h>(&self, history: &'h [Token]) -> &'h [Token] {
        crop_window(history, self.max_window, self.layout.transition_dim())
    }

    fn check_tokens(&self, tokens: &[Token], per_row: bool) -> Result<(), ModelError> {
        let max = self.layout.stop_token();
        match tokens.iter().position(|t| *t > max) {
            Some(i) => Err(ModelError::TokenOutOfRange {
                row: if per_row { i } else { 0 },
                token: tokens[i],
                max,
            }),
            None => Ok(()),
        }
    }

    fn evaluate(&mut self) -> Result<Logits, ModelError> {
        let width = self.layout.vocab_size + 1;
        let d = self.layout.transition_dim();
        let mut out = Array2::<f32>::zeros((self.histories.len(), width));
        for (row, history) in self.histories.iter().enumerate() {
            let window = crop_window(history, self.max_window, d);
            let mut logits = out.row_mut(row);
            let slice = logits
                .as_slice_mut()
                .ok_or_else(|| ModelError::InvalidCall("non-contiguous logits".into()))?;
            (self.logits_of)(window, history.len() % d, slice);
            if let Some(column) = slice.iter().position(|x| !x.is_finite()) {
                return Err(ModelError::NonFiniteLogits { row, column });
            }
        }
        self.calls.rows_evaluated += self.histories.len();
        Ok(out)
    }
}

/// TT's crop: a sequence longer than `max_window` loses `ceil(excess / d) * d` tokens from the
/// front, so the window still begins at an `s^0` token.
pub fn crop_window(history: &[Token], max_window: usize, d: usize) -> &[Token] {
    if history.len() <= max_window {
        return history;
    }
    let excess = history.len() - max_window;
    let crop = excess.div_ceil(d) * d;
    &history[crop.min(history.len())..]
}

impl SequenceModel for ClosedFormModel {
    fn layout(&self) -> Layout {
        self.layout
    }

    fn begin(
        &mut self,
        prefix: &[Token],
        rows: usize,
        max_window: usize,
    ) -> Result<Logits, ModelError> {
        self.calls.begin += 1;
        if rows == 0 {
            return Err(ModelError::InvalidCall("begin with zero rows".into()));
        }
        if prefix.is_empty() {
            return Err(ModelError::InvalidCall("begin with an empty prefix".into()));
        }
        if max_window == 0 {
            return Err(ModelError::InvalidCall(
                "max_window must be positive".into(),
            ));
        }
        self.check_tokens(prefix, false)?;
        self.max_window = max_window;
        self.histories = vec![prefix.to_vec(); rows];
        self.evaluate()
    }

    fn step(&mut self, tokens: &[Token]) -> Result<Logits, ModelError> {
        self.calls.step += 1;
        if tokens.len() != self.histories.len() {
            return Err(ModelError::InvalidCall(format!(
                "step with {} tokens for {} rows",
                tokens.len(),
                self.histories.len()
            )));
        }
        self.check_tokens(tokens, true)?;
        for (history, token) in self.histories.iter_mut().zip(tokens) {
            history.push(*token);
        }
        self.evaluate()
    }

    fn reorder(&mut self, parents: &[usize]) -> Result<(), ModelError> {
        self.calls.reorder += 1;
        let rows = self.histories.len();
        if let Some(bad) = parents.iter().find(|p| **p >= rows) {
            return Err(ModelError::InvalidCall(format!(
                "reorder parent {bad} out of range for {rows} rows"
            )));
        }
        self.histories = parents.iter().map(|p| self.histories[*p].clone()).collect();
        Ok(())
    }

    fn rows(&self) -> usize {
        self.histories.len()
    }

    fn history(&self, row: usize) -> &[Token] {
        &self.histories[row]
    }
}

/// Writes logits that put `peak` above every other bin by `height`, with the stop token far
/// below (`-30`): the softmax is then known in closed form, `e^height / (e^height + V - 1 +
/// e^-30)` on the peak.
pub fn peaked(out: &mut [f32], peak: usize, height: f32) {
    let stop = out.len() - 1;
    for (i, x) in out.iter_mut().enumerate() {
        *x = if i == stop {
            -30.0
        } else if i == peak {
            height
        } else {
            0.0
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> Layout {
        Layout {
            observation_dim: 1,
            action_dim: 1,
            vocab_size: 4,
        }
    }

    // Compared against TT's crop rule worked by hand: D = 4, window 7, history 10 -> drop 4.
    #[test]
    fn crops_whole_transitions_from_the_front() {
        let h: Vec<Token> = (0..10).collect();
        assert_eq!(crop_window(&h, 7, 4), &h[4..]);
        assert_eq!(crop_window(&h, 10, 4), &h[..]);
        assert_eq!(crop_window(&h, 5, 4), &h[8..]);
    }

    // The logit function sees the cropped window and the dimension of the next token.
    #[test]
    fn evaluates_the_rule_on_the_cropped_window() {
        let f: LogitFn = Arc::new(|w, dim, out| {
            peaked(out, (w.len() + dim) % 4, 1.0);
        });
        let mut m = ClosedFormModel::new(layout(), f);
        let l = m.begin(&[0, 1, 2, 3, 0], 2, 3).unwrap();
        // history 5 > 3: crop 4, window length 1; dim = 5 % 4 = 1 -> peak at 2.
        assert_eq!(l[[0, 2]], 1.0);
        let l = m.step(&[1, 2]).unwrap();
        assert_eq!(l.shape(), &[2, 5]);
        m.reorder(&[1, 1, 0]).unwrap();
        assert_eq!(m.rows(), 3);
        assert_eq!(m.history(0), &[0, 1, 2, 3, 0, 2]);
        assert_eq!(
            m.calls(),
            CallCounts {
                begin: 1,
                step: 1,
                reorder: 1,
                rows_evaluated: 4
            }
        );
    }

    #[test]
    fn rejects_bad_tokens_and_non_finite_logits() {
        let f: LogitFn = Arc::new(|w, _, out| {
            peaked(out, 0, if w.len() > 1 { f32::NAN } else { 1.0 });
        });
        let mut m = ClosedFormModel::new(layout(), f);
        assert!(matches!(
            m.begin(&[9], 1, 8),
            Err(ModelError::TokenOutOfRange { token: 9, .. })
        ));
        m.begin(&[0], 1, 8).unwrap();
        assert!(matches!(
            m.step(&[1]),
            Err(ModelError::NonFiniteLogits { row: 0, .. })
        ));
    }
}
