//! Re-filling the cache after TT's crop shifts every position: the windows of all beams are
//! recomputed, exactly, with as little work as their shared structure allows.

use super::kv::{KvCache, KvDims};
use super::run;
use crate::{ModelError, ModelTimings, Token};
use ndarray::Array2;
use ort::session::Session;

/// How a re-fill computes the windows' keys and values. Every strategy gives the logits of a
/// plain full-window forward pass (to float rounding); they differ only in cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RefillStrategy {
    /// One batched forward pass over every distinct window.
    Plain,
    /// The prefix common to all windows is computed once (a one-row forward pass) and tiled;
    /// the divergent suffixes are then run as batched cached steps.
    SharedPrefix,
    /// [`SharedPrefix`](Self::SharedPrefix) when a fixed cost model says it is cheaper, else
    /// [`Plain`](Self::Plain). The model compares one cached row-step, costing `decode_cost`
    /// row-tokens of a forward pass, with the plain pass. The choice depends only on the
    /// windows, so the same inputs always take the same path: the two paths agree only to float
    /// rounding, and a choice made from timings would let the machine's load change the numbers
    /// (the default, so that the same config and seed give the same numbers bit for bit).
    Auto {
        /// Relative cost of a cached row-step.
        decode_cost: f64,
    },
    /// As [`Auto`](Self::Auto), but once both kinds of run have been timed their measured
    /// per-row costs replace `decode_cost` (cached steps are less efficient per token: small
    /// matrix products, and every step reads the whole cache, by a factor that depends on the
    /// graph and the machine). Adapts to the machine, at the price of reproducibility: which
    /// path a re-fill takes, and so the logits' last bits, then depend on timings.
    AutoMeasured {
        /// Relative cost of a cached row-step used until it has been measured.
        decode_cost: f64,
    },
}

impl Default for RefillStrategy {
    fn default() -> Self {
        Self::Auto { decode_cost: 2.5 }
    }
}

/// The graphs and counters a re-fill needs.
pub(crate) struct Runner<'a> {
    pub prefill: &'a mut Session,
    pub decode: &'a mut Session,
    pub timings: &'a mut ModelTimings,
    pub dims: KvDims,
    pub vocab: usize,
}

fn common_prefix(windows: &[&[Token]]) -> usize {
    let first = windows[0];
    windows[1..].iter().fold(first.len(), |p, w| {
        first[..p]
            .iter()
            .zip(w.iter())
            .take_while(|(a, b)| a == b)
            .count()
    })
}

/// Measured cost of a cached row-step over a forward-pass row-token, once both were timed.
fn measured_ratio(t: &ModelTimings) -> Option<f64> {
    if t.decode_rows == 0 || t.prefill_tokens == 0 {
        return None;
    }
    let decode = t.decode_time.as_secs_f64() / t.decode_rows as f64;
    let prefill = t.prefill_time.as_secs_f64() / t.prefill_tokens as f64;
    (prefill > 0.0).then(|| decode / prefill)
}

/// Whether a re-fill of `w` windows of `t` tokens sharing a `p`-token prefix runs the prefix
/// once and the suffixes as cached steps.
fn use_shared_prefix(
    strategy: RefillStrategy,
    timings: &ModelTimings,
    w: usize,
    t: usize,
    p: usize,
) -> bool {
    let possible = w > 1 && p > 0 && p < t;
    let cheaper = |ratio: f64| (p as f64 + ratio * ((t - p) * w) as f64) < (w * t) as f64;
    match strategy {
        RefillStrategy::Plain => false,
        RefillStrategy::SharedPrefix => possible,
        RefillStrategy::Auto { decode_cost } => possible && cheaper(decode_cost),
        RefillStrategy::AutoMeasured { decode_cost } => {
            possible && cheaper(measured_ratio(timings).unwrap_or(decode_cost))
        }
    }
}

/// Computes logits after the last token of each window (`[W, V+1]`) and a `capacity`-position
/// cache of `W` slots, slot `i` holding window `i`. Windows have equal lengths.
pub(crate) fn refill(
    r: &mut Runner<'_>,
    strategy: RefillStrategy,
    windows: &[&[Token]],
    capacity: usize,
) -> Result<(Array2<f32>, KvCache), ModelError> {
    r.timings.refills += 1;
    let w = windows.len();
    let t = windows[0].len();
    let p = if w > 1 { common_prefix(windows) } else { t };
    let shared = use_shared_prefix(strategy, r.timings, w, t, p);
    if !shared {
        return run::prefill(r.prefill, r.timings, r.dims, r.vocab, windows, capacity);
    }
    tracing::trace!(rows = w, window = t, shared = p, "shared-prefix refill");
    let (_, head) = run::prefill(
        r.prefill,
        r.timings,
        r.dims,
        r.vocab,
        &[&windows[0][..p]],
        capacity,
    )?;
    let mut cache = head.gather(r.dims, &vec![0; w])?;
    let mut column: Vec<Token> = vec![0; w];
    let mut logits = None;
    for pos in p..t {
        for (c, win) in column.iter_mut().zip(windows) {
            *c = win[pos];
        }
        let (l, next) = run::decode(r.decode, r.timings, r.dims, r.vocab, cache, &column)?;
        cache = next;
        logits = Some(l);
    }
    let logits = logits.expect("shared refills have p < t");
    Ok((logits, cache))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    /// Timings of a machine where a cached row-step measured 100x a forward-pass row-token.
    fn slow_decode() -> ModelTimings {
        ModelTimings {
            prefill_time: Duration::from_millis(10),
            prefill_tokens: 1000,
            decode_time: Duration::from_millis(100),
            decode_rows: 100,
            ..ModelTimings::default()
        }
    }

    #[test]
    fn auto_ignores_timings_and_measured_follows_them() {
        // 64 windows of 100 tokens sharing 90: plain = 6400 row-tokens; shared at the fixed
        // ratio 2.5 = 90 + 2.5 * 640 = 1690 (cheaper); at the measured 100 = 64090 (dearer).
        let (w, t, p) = (64, 100, 90);
        let fixed = RefillStrategy::Auto { decode_cost: 2.5 };
        let measured = RefillStrategy::AutoMeasured { decode_cost: 2.5 };
        for timings in [ModelTimings::default(), slow_decode()] {
            assert!(use_shared_prefix(fixed, &timings, w, t, p));
        }
        assert!(use_shared_prefix(
            measured,
            &ModelTimings::default(),
            w,
            t,
            p
        ));
        assert!(!use_shared_prefix(measured, &slow_decode(), w, t, p));
        assert_eq!(RefillStrategy::default(), fixed);
    }

    #[test]
    fn nothing_to_share_runs_plain() {
        // One window, no common prefix, or windows identical to the end: no shared pass.
        for strategy in [
            RefillStrategy::SharedPrefix,
            RefillStrategy::Auto { decode_cost: 0.0 },
        ] {
            let t = ModelTimings::default();
            assert!(!use_shared_prefix(strategy, &t, 1, 10, 5));
            assert!(!use_shared_prefix(strategy, &t, 4, 10, 0));
            assert!(!use_shared_prefix(strategy, &t, 4, 10, 10));
        }
        assert!(!use_shared_prefix(
            RefillStrategy::Plain,
            &ModelTimings::default(),
            4,
            10,
            5
        ));
    }
}
