//! The slots of a model step, shared by the cached implementations: the rows' tokens become
//! new slots (distinct (parent slot, token) pairs), slots with equal histories merge, and a
//! slot's error is reported at a row that reads it.

use std::collections::HashMap;

use crate::metadata::ModelMetadata;
use crate::{Logits, ModelError, Token};
use ndarray::Array2;

/// The slots of the step: for each new slot its parent slot and token, and the slot each
/// requested row reads.
pub(crate) struct NewSlots {
    pub parents: Vec<usize>,
    pub tokens: Vec<Token>,
    pub row_slot: Vec<usize>,
}

impl NewSlots {
    /// The rows `picks` continued with `tokens`; with `deduplicate`, rows of one parent slot
    /// that sampled one token share a slot.
    pub fn of(row_slot: &[usize], picks: &[usize], tokens: &[Token], deduplicate: bool) -> Self {
        let n = picks.len();
        let mut s = NewSlots {
            parents: Vec::with_capacity(n),
            tokens: Vec::with_capacity(n),
            row_slot: Vec::with_capacity(n),
        };
        if deduplicate {
            let mut seen: HashMap<(usize, Token), usize> = HashMap::with_capacity(n);
            for &r in picks {
                let key = (row_slot[r], tokens[r]);
                let next = s.parents.len();
                let slot = *seen.entry(key).or_insert(next);
                if slot == next {
                    s.parents.push(key.0);
                    s.tokens.push(key.1);
                }
                s.row_slot.push(slot);
            }
        } else {
            s.parents.extend(picks.iter().map(|&r| row_slot[r]));
            s.tokens.extend(picks.iter().map(|&r| tokens[r]));
            s.row_slot.extend(0..n);
        }
        s
    }

    /// Whether slot `i` continues slot `i` for every slot of `count`.
    pub fn is_identity(&self, count: usize) -> bool {
        self.parents.len() == count && self.parents.iter().enumerate().all(|(i, &p)| i == p)
    }

    /// The new slots' histories: their parents' with the token appended (in place when every
    /// slot continues itself, the usual case).
    pub fn histories(&self, slot_hist: &mut Vec<Vec<Token>>) -> Vec<Vec<Token>> {
        if self.is_identity(slot_hist.len()) {
            let mut h = std::mem::take(slot_hist);
            for (h, &t) in h.iter_mut().zip(&self.tokens) {
                h.push(t);
            }
            return h;
        }
        self.parents
            .iter()
            .zip(&self.tokens)
            .map(|(&p, &t)| {
                let old = &slot_hist[p];
                let mut h = Vec::with_capacity(old.len() + 1);
                h.extend_from_slice(old);
                h.push(t);
                h
            })
            .collect()
    }
}

/// Merges slots whose histories are equal (different parents can reach the same history),
/// remapping `row_slot`.
pub(crate) fn merge_equal_histories(
    hist: Vec<Vec<Token>>,
    row_slot: &mut [usize],
) -> Vec<Vec<Token>> {
    let mut seen: HashMap<&[Token], usize> = HashMap::with_capacity(hist.len());
    let mut remap = Vec::with_capacity(hist.len());
    let mut keep = Vec::with_capacity(hist.len());
    for (i, h) in hist.iter().enumerate() {
        let next = keep.len();
        let slot = *seen.entry(&h[..]).or_insert(next);
        if slot == next {
            keep.push(i);
        }
        remap.push(slot);
    }
    if keep.len() == hist.len() {
        return hist;
    }
    for s in row_slot.iter_mut() {
        *s = remap[*s];
    }
    let mut taken: Vec<Option<Vec<Token>>> = hist.into_iter().map(Some).collect();
    keep.iter()
        .map(|&i| taken[i].take().expect("kept once"))
        .collect()
}

/// A non-finite logit reported at the first batch row that holds the offending slot.
pub(crate) fn at_row(e: ModelError, row_slot: &[usize]) -> ModelError {
    match e {
        ModelError::NonFiniteLogits { row: slot, column } => ModelError::NonFiniteLogits {
            row: row_slot.iter().position(|&s| s == slot).unwrap_or(slot),
            column,
        },
        other => other,
    }
}

/// The first non-finite logit, as an error naming its row and column.
pub(crate) fn check_finite(logits: &Array2<f32>) -> Result<(), ModelError> {
    for (row, r) in logits.outer_iter().enumerate() {
        if let Some(column) = r.iter().position(|x| !x.is_finite()) {
            return Err(ModelError::NonFiniteLogits { row, column });
        }
    }
    Ok(())
}

/// Rows of `per_slot` picked by `row_slot`.
pub(crate) fn expand(per_slot: &Array2<f32>, row_slot: &[usize]) -> Logits {
    let mut out = Array2::zeros((row_slot.len(), per_slot.ncols()));
    for (mut dst, &s) in out.outer_iter_mut().zip(row_slot) {
        dst.assign(&per_slot.row(s));
    }
    out
}

/// Checks `reorder`'s parents against a batch of `rows`.
pub(crate) fn check_parents(parents: &[usize], rows: usize) -> Result<(), ModelError> {
    if parents.is_empty() {
        return Err(ModelError::InvalidCall(
            "reorder needs at least one parent".into(),
        ));
    }
    if let Some(&p) = parents.iter().find(|&&p| p >= rows) {
        return Err(ModelError::InvalidCall(format!(
            "reorder parent {p} is out of range (batch has {rows} rows)"
        )));
    }
    Ok(())
}

/// Checks `begin`'s arguments against the model: a non-empty prefix of valid tokens, at least
/// one row, and a window between one transition and the block size.
pub(crate) fn check_begin(
    meta: &ModelMetadata,
    prefix: &[Token],
    rows: usize,
    max_window: usize,
) -> Result<(), ModelError> {
    let d = meta.transition_dim;
    if prefix.is_empty() || rows == 0 {
        return Err(ModelError::InvalidCall(format!(
            "begin needs a non-empty prefix and rows >= 1 (got {} tokens, {rows} rows)",
            prefix.len()
        )));
    }
    if max_window < d || max_window > meta.block_size {
        return Err(ModelError::InvalidCall(format!(
            "max_window {max_window} must be between one transition ({d}) and block_size {}",
            meta.block_size
        )));
    }
    let max = meta.vocab_size as Token;
    match prefix.iter().find(|&&t| t > max) {
        Some(&token) => Err(ModelError::TokenOutOfRange { row: 0, token, max }),
        None => Ok(()),
    }
}

/// The batch a cached model keeps between calls: every row's slot, every slot's full history,
/// the window, and the model's own per-slot state `C` (its cache).
pub(crate) struct Batch<C> {
    pub max_window: usize,
    /// Start of the current window in every history (all beams have the same length).
    pub start: usize,
    /// Full history of each slot.
    pub slot_hist: Vec<Vec<Token>>,
    /// Slot of each row.
    pub row_slot: Vec<usize>,
    /// The model's state of the slots.
    pub cache: C,
}

impl<C> Batch<C> {
    /// Keeps the rows `parents` (duplicates allowed): rows are only renamed, no slot moves.
    pub fn reorder(&mut self, parents: &[usize]) -> Result<(), ModelError> {
        check_parents(parents, self.row_slot.len())?;
        self.row_slot = parents.iter().map(|&p| self.row_slot[p]).collect();
        Ok(())
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.row_slot.len()
    }

    /// The full history of row `row` (empty past the last row).
    pub fn history(&self, row: usize) -> &[Token] {
        match self.row_slot.get(row) {
            Some(&s) => &self.slot_hist[s],
            None => &[],
        }
    }
}

/// The rows a step computes (`keep`, or every row of `rows`), after checking `tokens` (one per
/// row, each at most `vocab`, the stop token) and `keep`.
pub(crate) fn checked_picks(
    rows: usize,
    vocab: usize,
    tokens: &[Token],
    keep: Option<&[usize]>,
) -> Result<Vec<usize>, ModelError> {
    if tokens.len() != rows {
        return Err(ModelError::InvalidCall(format!(
            "step got {} tokens for {rows} rows",
            tokens.len()
        )));
    }
    let max = vocab as Token;
    if let Some((row, &token)) = tokens.iter().enumerate().find(|(_, &t)| t > max) {
        return Err(ModelError::TokenOutOfRange { row, token, max });
    }
    match keep {
        Some(k) => {
            check_parents(k, rows)?;
            Ok(k.to_vec())
        }
        None => Ok((0..rows).collect()),
    }
}
