//! One model step (`step`, `step_and_reorder`) of [`OnnxModel`]: the rows' tokens become new
//! slots (distinct (parent slot, token) pairs), their histories grow by one token, and either
//! the cached decode graph runs one token per slot or, when the window crossed a crop
//! boundary, the cache is re-filled for the new windows ([`refill`]).

use std::collections::HashMap;
use std::time::Instant;

use super::kv::KvCache;
use super::{check_finite, check_parents, expand, refill, run, Beams, OnnxModel};
use crate::crop::window_start;
use crate::{Logits, ModelError, SequenceModel, Token};

/// The slots of the step: for each new slot its parent slot and token, and the slot each
/// requested row reads.
struct NewSlots {
    parents: Vec<usize>,
    tokens: Vec<Token>,
    row_slot: Vec<usize>,
}

impl NewSlots {
    /// The rows `picks` continued with `tokens`; with `deduplicate`, rows of one parent slot
    /// that sampled one token share a slot.
    fn of(row_slot: &[usize], picks: &[usize], tokens: &[Token], deduplicate: bool) -> Self {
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
    fn is_identity(&self, count: usize) -> bool {
        self.parents.len() == count && self.parents.iter().enumerate().all(|(i, &p)| i == p)
    }

    /// The new slots' histories: their parents' with the token appended (in place when every
    /// slot continues itself, the usual case).
    fn histories(&self, slot_hist: &mut Vec<Vec<Token>>) -> Vec<Vec<Token>> {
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
fn merge_equal_histories(hist: Vec<Vec<Token>>, row_slot: &mut [usize]) -> Vec<Vec<Token>> {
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
fn at_row(e: ModelError, row_slot: &[usize]) -> ModelError {
    match e {
        ModelError::NonFiniteLogits { row: slot, column } => ModelError::NonFiniteLogits {
            row: row_slot.iter().position(|&s| s == slot).unwrap_or(slot),
            column,
        },
        other => other,
    }
}

impl OnnxModel {
    /// `step`, optionally followed by keeping rows `keep`: only the kept rows are computed.
    pub(super) fn advance(
        &mut self,
        tokens: &[Token],
        keep: Option<&[usize]>,
    ) -> Result<Logits, ModelError> {
        let called = Instant::now();
        let before = self.timings.runtime;
        let picks = self.checked_picks(tokens, keep)?;
        self.timings.requested_rows += picks.len() as u64;
        let beams = self
            .beams
            .as_mut()
            .ok_or_else(|| ModelError::InvalidCall("step before begin".into()))?;
        let mut slots = NewSlots::of(&beams.row_slot, &picks, tokens, self.options.deduplicate);
        let cache = beams.cache.take().ok_or_else(|| {
            ModelError::InvalidCall("the previous call failed; call begin again".into())
        })?;
        let mut hist = slots.histories(&mut beams.slot_hist);
        let start = window_start(hist[0].len(), beams.max_window, self.meta.transition_dim);
        let max_window = beams.max_window;
        let same_window = start == beams.start;
        let computed = if same_window {
            self.decode_step(cache, &slots)
        } else {
            drop(cache);
            if self.options.deduplicate {
                hist = merge_equal_histories(hist, &mut slots.row_slot);
            }
            self.refill_windows(&hist, start, max_window)
        };
        let checked = computed.and_then(|(logits, cache)| {
            check_finite(&logits)
                .map(|()| (logits, cache))
                .map_err(|e| at_row(e, &slots.row_slot))
        });
        let (logits, cache) = match checked {
            Ok(x) => x,
            Err(e) => {
                self.beams = None;
                return Err(e);
            }
        };
        let out = expand(&logits, &slots.row_slot);
        self.beams = Some(Beams {
            max_window,
            start,
            slot_hist: hist,
            row_slot: slots.row_slot,
            cache: Some(cache),
        });
        self.finish(called, before);
        Ok(out)
    }

    /// The rows to compute (`keep`, or every row), after checking the tokens and `keep`.
    fn checked_picks(
        &self,
        tokens: &[Token],
        keep: Option<&[usize]>,
    ) -> Result<Vec<usize>, ModelError> {
        let rows = self.rows();
        if tokens.len() != rows {
            return Err(ModelError::InvalidCall(format!(
                "step got {} tokens for {rows} rows",
                tokens.len()
            )));
        }
        let max = self.meta.vocab_size as Token;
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

    /// One cached decode step of the new slots (the window did not move).
    fn decode_step(
        &mut self,
        cache: KvCache,
        slots: &NewSlots,
    ) -> Result<(ndarray::Array2<f32>, KvCache), ModelError> {
        let cache = if slots.is_identity(cache.slots) {
            cache
        } else {
            cache.gather(self.dims, &slots.parents)?
        };
        run::decode(
            &mut self.decode,
            &mut self.timings,
            self.dims,
            self.meta.vocab_size,
            cache,
            &slots.tokens,
        )
    }

    /// A cache re-fill for the slots' windows from `start` (the window crossed a crop boundary).
    fn refill_windows(
        &mut self,
        hist: &[Vec<Token>],
        start: usize,
        max_window: usize,
    ) -> Result<(ndarray::Array2<f32>, KvCache), ModelError> {
        let windows: Vec<&[Token]> = hist.iter().map(|h| &h[start..]).collect();
        let mut runner = refill::Runner {
            prefill: &mut self.prefill,
            decode: &mut self.decode,
            extend: self.extend.as_mut().filter(|_| self.options.extend),
            timings: &mut self.timings,
            dims: self.dims,
            vocab: self.meta.vocab_size,
        };
        refill::refill(&mut runner, self.options.refill, &windows, max_window)
    }
}
