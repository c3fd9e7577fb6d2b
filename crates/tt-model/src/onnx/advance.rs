//! One model step (`step`, `step_and_reorder`) of [`OnnxModel`]: the rows' tokens become new
//! slots (distinct (parent slot, token) pairs), their histories grow by one token, and either
//! the cached decode graph runs one token per slot or, when the window crossed a crop
//! boundary, the cache is re-filled for the new windows ([`refill`]).

use std::time::Instant;

use super::kv::KvCache;
use super::{check_finite, expand, refill, run, Beams, OnnxModel};
use crate::crop::window_start;
use crate::slots::{at_row, checked_picks, merge_equal_histories, NewSlots};
use crate::{Logits, ModelError, SequenceModel, Token};

impl OnnxModel {
    /// `step`, optionally followed by keeping rows `keep`: only the kept rows are computed.
    pub(super) fn advance(
        &mut self,
        tokens: &[Token],
        keep: Option<&[usize]>,
    ) -> Result<Logits, ModelError> {
        let called = Instant::now();
        let before = self.timings.runtime;
        let picks = checked_picks(self.rows(), self.meta.vocab_size, tokens, keep)?;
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
