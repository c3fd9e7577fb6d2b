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
    /// [`SharedPrefix`](Self::SharedPrefix) when the cost model says it is cheaper, else
    /// [`Plain`](Self::Plain). The cost model compares one cached row-step with one row-token
    /// of a forward pass; cached steps are less efficient per token (small matrix products,
    /// and every step reads the whole cache), by a factor that depends on the graph and the
    /// machine, so it is measured: once both kinds of run have been timed, their measured
    /// per-row costs replace `decode_cost`.
    Auto {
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
    let shared = match strategy {
        RefillStrategy::Plain => false,
        RefillStrategy::SharedPrefix => w > 1 && p > 0 && p < t,
        RefillStrategy::Auto { decode_cost } => {
            let ratio = measured_ratio(r.timings).unwrap_or(decode_cost);
            w > 1 && p > 0 && p < t && (p as f64 + ratio * ((t - p) * w) as f64) < (w * t) as f64
        }
    };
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
