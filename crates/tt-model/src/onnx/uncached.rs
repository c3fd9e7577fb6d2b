//! TT's own decoding, without a cache: the reference the cached path is measured against.

use super::OnnxModel;
use crate::crop::window_start;
use crate::{Layout, Logits, ModelError, ModelTimings, SequenceModel, Token};
use ndarray::Array2;

/// Decodes the way TT's planner does: every step re-runs one batched full-window forward pass
/// over every beam's cropped window and keeps the last position. Exact by construction and
/// slow; it exists so that benchmarks and decoder tests can compare against TT's cost and
/// behaviour on the same weights.
pub struct UncachedModel<'m> {
    model: &'m mut OnnxModel,
    histories: Vec<Vec<Token>>,
    max_window: usize,
}

impl<'m> UncachedModel<'m> {
    /// Wraps `model`; its own cached state is left untouched.
    pub fn new(model: &'m mut OnnxModel) -> Self {
        Self {
            model,
            histories: Vec::new(),
            max_window: 0,
        }
    }

    fn logits(&mut self) -> Result<Logits, ModelError> {
        let len = self.histories[0].len();
        let start = window_start(len, self.max_window, self.model.layout().transition_dim());
        let windows: Vec<&[Token]> = self.histories.iter().map(|h| &h[start..]).collect();
        let all = self.model.forward_windows(&windows)?;
        let mut out = Array2::zeros((windows.len(), all[0].ncols()));
        for (mut row, l) in out.outer_iter_mut().zip(&all) {
            row.assign(&l.row(l.nrows() - 1));
        }
        Ok(out)
    }
}

impl SequenceModel for UncachedModel<'_> {
    fn layout(&self) -> Layout {
        self.model.layout()
    }

    fn begin(
        &mut self,
        prefix: &[Token],
        rows: usize,
        max_window: usize,
    ) -> Result<Logits, ModelError> {
        let d = self.model.layout().transition_dim();
        let block = self.model.metadata().block_size;
        if prefix.is_empty() || rows == 0 || max_window < d || max_window > block {
            return Err(ModelError::InvalidCall(format!(
                "begin needs a non-empty prefix, rows >= 1 and {d} <= max_window <= {block}"
            )));
        }
        self.max_window = max_window;
        self.histories = vec![prefix.to_vec(); rows];
        self.logits()
    }

    fn step(&mut self, tokens: &[Token]) -> Result<Logits, ModelError> {
        if self.histories.is_empty() || tokens.len() != self.histories.len() {
            return Err(ModelError::InvalidCall(format!(
                "step got {} tokens for {} rows",
                tokens.len(),
                self.histories.len()
            )));
        }
        for (h, &t) in self.histories.iter_mut().zip(tokens) {
            h.push(t);
        }
        self.logits()
    }

    fn reorder(&mut self, parents: &[usize]) -> Result<(), ModelError> {
        let rows = self.histories.len();
        if parents.is_empty() || parents.iter().any(|&p| p >= rows) {
            return Err(ModelError::InvalidCall(format!(
                "reorder parents must be non-empty and below {rows}"
            )));
        }
        self.histories = parents.iter().map(|&p| self.histories[p].clone()).collect();
        Ok(())
    }

    fn rows(&self) -> usize {
        self.histories.len()
    }

    fn history(&self, row: usize) -> &[Token] {
        self.histories.get(row).map_or(&[], |h| h)
    }

    fn timings(&self) -> ModelTimings {
        self.model.timings
    }
}
