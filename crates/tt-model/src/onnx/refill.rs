//! Re-filling the cache after TT's crop shifts every position: the windows of all beams are
//! recomputed, exactly, with as little work as their shared structure allows.

use super::kv::{KvCache, KvDims};
use super::prefix_tree::{Level, PrefixTree, StretchCosts};
use super::run;
use crate::{ModelError, ModelTimings, Token};
use ndarray::{Array2, Axis};
use ort::session::Session;

/// How a re-fill computes the windows' keys and values. Every strategy gives the logits of a
/// plain full-window forward pass (to float rounding); they differ only in cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RefillStrategy {
    /// One batched forward pass over every distinct window.
    Plain,
    /// The prefix common to all windows is computed once (a one-row forward pass) and tiled;
    /// the divergent suffixes are then run as batched cached steps, one row per window.
    SharedPrefix,
    /// The common prefix is computed once, then every distinct (position, prefix) below it
    /// once, as batched cached steps over the nodes of the windows' prefix tree: rows that
    /// share a prefix share its keys and values. Generalises [`SharedPrefix`](Self::SharedPrefix),
    /// whose suffix rows it never exceeds.
    PrefixTree,
    /// [`PrefixTree`](Self::PrefixTree) when a fixed cost model says it is cheaper, else
    /// [`Plain`](Self::Plain). The model charges a forward pass one unit per row-token and a
    /// cached row-step `decode_cost` units. Plain costs `W * t`; the tree costs its shared prefix
    /// `p` once plus `decode_cost` per node below it (a node inside a multi-token pass counts
    /// as a fixed fraction of a step). It is a function of the windows only, so the same inputs
    /// always take the same path: the paths agree only to float rounding, and a choice made
    /// from timings would let the machine's load change the numbers (the default, so that the
    /// same config and seed give the same numbers bit for bit).
    Auto {
        /// Relative cost of a cached row-step.
        decode_cost: f64,
    },
    /// The default until 2026-12-16: [`SharedPrefix`](Self::SharedPrefix) when
    /// `p + decode_cost * W * (t - p) < W * t`, else [`Plain`](Self::Plain). Kept so that records
    /// made before the prefix tree became the default can be replayed bit for bit, and so that
    /// benchmarks can measure the change in one run.
    AutoSharedPrefix {
        /// Relative cost of a cached row-step.
        decode_cost: f64,
    },
    /// As [`Auto`](Self::Auto), but once both kinds of run have been timed their measured
    /// per-row costs replace `decode_cost`. Adapts to the machine, at the price of
    /// reproducibility: which path a re-fill takes, and so the logits' last bits, then depend
    /// on timings.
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

impl std::fmt::Display for RefillStrategy {
    /// A stable name for records' provenance: `plain`, `shared-prefix`, `prefix-tree`,
    /// `auto-prefix-tree(decode_cost=2.5)`, `auto-shared-prefix(decode_cost=2.5)`,
    /// `auto-measured-prefix-tree(decode_cost=2.5)`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Plain => write!(f, "plain"),
            Self::SharedPrefix => write!(f, "shared-prefix"),
            Self::PrefixTree => write!(f, "prefix-tree"),
            Self::Auto { decode_cost } => {
                write!(f, "auto-prefix-tree(decode_cost={decode_cost})")
            }
            Self::AutoSharedPrefix { decode_cost } => {
                write!(f, "auto-shared-prefix(decode_cost={decode_cost})")
            }
            Self::AutoMeasured { decode_cost } => {
                write!(f, "auto-measured-prefix-tree(decode_cost={decode_cost})")
            }
        }
    }
}

/// The graphs and counters a re-fill needs.
pub(crate) struct Runner<'a> {
    pub prefill: &'a mut Session,
    pub decode: &'a mut Session,
    /// Format 3's multi-token cached pass, when the model has one.
    pub extend: Option<&'a mut Session>,
    pub timings: &'a mut ModelTimings,
    pub dims: KvDims,
    pub vocab: usize,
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

/// How one re-fill runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Path {
    Plain,
    SharedPrefix,
    Tree,
}

/// The cost model: plain `w * t` row-tokens against the tree's `p + ratio * nodes`.
fn tree_is_cheaper(ratio: f64, w: usize, t: usize, p: usize, nodes: f64) -> bool {
    (p as f64 + ratio * nodes) < (w * t) as f64
}

/// What a re-fill's cached passes cost with the extend graph, in forward row-tokens, apart
/// from a cached row-step (the strategy's `decode_cost`): a multi-token row-token about as much
/// as a forward row-token (it reads the cache once for all its tokens and multiplies them as one
/// matrix), a runtime call as much as a few dozen row-tokens, a copied cache position a
/// hundredth. Fixed figures (`docs/model-performance.md`), so that the path depends on the
/// windows only.
fn stretch_costs(decode_cost: f64) -> StretchCosts {
    StretchCosts {
        step: decode_cost,
        token: 1.1,
        call: 32.0,
        copy: 0.01,
    }
}

/// The path a re-fill of `w` windows of `t` tokens, sharing a `p`-token prefix and with
/// prefix-tree nodes below it that cost `nodes` cached row-steps, takes under `strategy`.
fn choose_path(
    strategy: RefillStrategy,
    timings: &ModelTimings,
    w: usize,
    t: usize,
    p: usize,
    nodes: f64,
) -> Path {
    // Sharing needs a root to share (p > 0) and something below it.
    let possible = w > 1 && p > 0 && p < t;
    let tree_if = |cheaper: bool| {
        if possible && cheaper {
            Path::Tree
        } else {
            Path::Plain
        }
    };
    match strategy {
        RefillStrategy::Plain => Path::Plain,
        RefillStrategy::SharedPrefix if possible => Path::SharedPrefix,
        RefillStrategy::SharedPrefix => Path::Plain,
        RefillStrategy::PrefixTree => tree_if(true),
        RefillStrategy::Auto { decode_cost } => {
            tree_if(tree_is_cheaper(decode_cost, w, t, p, nodes))
        }
        RefillStrategy::AutoSharedPrefix { decode_cost } => {
            let rows = (w * (t - p.min(t))) as f64;
            if possible && tree_is_cheaper(decode_cost, w, t, p, rows) {
                Path::SharedPrefix
            } else {
                Path::Plain
            }
        }
        RefillStrategy::AutoMeasured { decode_cost } => {
            let ratio = measured_ratio(timings).unwrap_or(decode_cost);
            tree_if(tree_is_cheaper(ratio, w, t, p, nodes))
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
    let tree = PrefixTree::new(windows);
    let p = tree.shared;
    let ratio = match strategy {
        RefillStrategy::AutoMeasured { decode_cost } => {
            measured_ratio(r.timings).unwrap_or(decode_cost)
        }
        RefillStrategy::Auto { decode_cost } | RefillStrategy::AutoSharedPrefix { decode_cost } => {
            decode_cost
        }
        _ => 2.5,
    };
    // The tree's cost in cached row-steps, as `choose_path` compares it with a plain pass.
    let stretches = r
        .extend
        .is_some()
        .then(|| tree.stretches(&stretch_costs(ratio)));
    let cost = match &stretches {
        Some((_, c)) => c / ratio,
        None => tree.stepwise_cost(),
    };
    match choose_path(strategy, r.timings, w, t, p, cost) {
        Path::Plain => run::prefill(r.prefill, r.timings, r.dims, r.vocab, windows, capacity),
        Path::SharedPrefix => shared_prefix(r, windows, p, capacity),
        Path::Tree => prefix_tree(r, windows, &tree, stretches.map(|s| s.0), capacity),
    }
}

/// The common prefix once, then every window's suffix as one cached row per window.
fn shared_prefix(
    r: &mut Runner<'_>,
    windows: &[&[Token]],
    p: usize,
    capacity: usize,
) -> Result<(Array2<f32>, KvCache), ModelError> {
    let (w, t) = (windows.len(), windows[0].len());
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

/// One cached step per level (the levels continue their nodes in place).
fn step_levels(
    r: &mut Runner<'_>,
    levels: &[Level],
    mut cache: KvCache,
) -> Result<(Array2<f32>, KvCache), ModelError> {
    let mut logits = None;
    for level in levels {
        let (l, next) = run::decode(r.decode, r.timings, r.dims, r.vocab, cache, &level.tokens)?;
        logits = Some(l);
        cache = next;
    }
    let logits =
        logits.ok_or_else(|| ModelError::InvalidCall("an empty re-fill stretch".into()))?;
    Ok((logits, cache))
}

/// The common prefix once, then the prefix tree below it: with the extend graph, one
/// multi-token pass per stretch of `stretches` (the nodes of its last level from their
/// ancestors above it, whose cache rows are copied where they move); without it, one cached
/// step per level, cache rows regathered only where the tree branches.
fn prefix_tree(
    r: &mut Runner<'_>,
    windows: &[&[Token]],
    tree: &PrefixTree,
    stretches: Option<Vec<std::ops::Range<usize>>>,
    capacity: usize,
) -> Result<(Array2<f32>, KvCache), ModelError> {
    tracing::trace!(
        rows = windows.len(),
        window = windows[0].len(),
        shared = tree.shared,
        nodes = tree.nodes(),
        "prefix-tree refill"
    );
    let (mut logits, mut cache) = run::prefill(
        r.prefill,
        r.timings,
        r.dims,
        r.vocab,
        &[&windows[0][..tree.shared]],
        capacity,
    )?;
    match (stretches, r.extend.as_deref_mut()) {
        (Some(stretches), Some(extend)) => {
            for segment in stretches {
                let (ancestors, rows) = tree.stretch_rows(segment.clone());
                let in_place = ancestors.len() == cache.slots
                    && ancestors.iter().enumerate().all(|(i, &a)| i == a);
                if !in_place {
                    cache = cache.gather(r.dims, &ancestors)?;
                }
                let (l, next) = if segment.len() == 1 {
                    let tokens: Vec<Token> = rows.iter().map(|row| row[0]).collect();
                    run::decode(r.decode, r.timings, r.dims, r.vocab, cache, &tokens)?
                } else {
                    let rows: Vec<&[Token]> = rows.iter().map(Vec::as_slice).collect();
                    run::extend(extend, r.timings, r.dims, r.vocab, cache, &rows)?
                };
                logits = l;
                cache = next;
            }
        }
        _ => {
            for (i, level) in tree.levels.iter().enumerate() {
                if !level.continues_in_place(cache.slots) {
                    cache = cache.gather(r.dims, &level.parents)?;
                }
                let (l, next) = step_levels(r, &tree.levels[i..i + 1], cache)?;
                logits = l;
                cache = next;
            }
        }
    }
    let leaves = &tree.leaf_of_window;
    let identity = leaves.len() == cache.slots && leaves.iter().enumerate().all(|(i, &n)| i == n);
    if !identity {
        logits = logits.select(Axis(0), leaves);
        cache = cache.gather(r.dims, leaves)?;
    }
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
        // 64 windows of 100 tokens sharing 90, 640 tree nodes below the root: plain = 6400
        // row-tokens; the tree at the fixed ratio 2.5 = 90 + 2.5 * 640 = 1690 (cheaper); at the
        // measured 100 = 64090 (dearer).
        let (w, t, p, nodes) = (64, 100, 90, 640.0);
        let fixed = RefillStrategy::Auto { decode_cost: 2.5 };
        let measured = RefillStrategy::AutoMeasured { decode_cost: 2.5 };
        for timings in [ModelTimings::default(), slow_decode()] {
            assert_eq!(choose_path(fixed, &timings, w, t, p, nodes), Path::Tree);
        }
        let idle = ModelTimings::default();
        assert_eq!(choose_path(measured, &idle, w, t, p, nodes), Path::Tree);
        let slow = slow_decode();
        assert_eq!(choose_path(measured, &slow, w, t, p, nodes), Path::Plain);
        assert_eq!(RefillStrategy::default(), fixed);
    }

    #[test]
    fn auto_counts_tree_nodes_not_suffix_rows() {
        // 64 windows of 100 sharing 40: their suffixes are 64 * 60 = 3840 rows, which at 2.5
        // cost 9640 > 6400 (plain wins); if they share most of their suffixes, as beams that
        // descend from few ancestors do, 1000 tree nodes cost 40 + 2500 (the tree wins).
        let auto = RefillStrategy::Auto { decode_cost: 2.5 };
        let t = ModelTimings::default();
        assert_eq!(choose_path(auto, &t, 64, 100, 40, 3840.0), Path::Plain);
        assert_eq!(choose_path(auto, &t, 64, 100, 40, 1000.0), Path::Tree);
    }

    #[test]
    fn nothing_to_share_runs_plain() {
        // One window, no common prefix, or windows identical to the end: no shared pass.
        let t = ModelTimings::default();
        for strategy in [
            RefillStrategy::SharedPrefix,
            RefillStrategy::PrefixTree,
            RefillStrategy::Auto { decode_cost: 0.0 },
        ] {
            assert_eq!(choose_path(strategy, &t, 1, 10, 5, 5.0), Path::Plain);
            assert_eq!(choose_path(strategy, &t, 4, 10, 0, 40.0), Path::Plain);
            assert_eq!(choose_path(strategy, &t, 4, 10, 10, 0.0), Path::Plain);
        }
        assert_eq!(
            choose_path(RefillStrategy::Plain, &t, 4, 10, 5, 5.0),
            Path::Plain
        );
        assert_eq!(
            choose_path(RefillStrategy::SharedPrefix, &t, 4, 10, 5, 5.0),
            Path::SharedPrefix
        );
    }

    #[test]
    fn provenance_names_are_stable() {
        assert_eq!(
            RefillStrategy::default().to_string(),
            "auto-prefix-tree(decode_cost=2.5)"
        );
        assert_eq!(RefillStrategy::PrefixTree.to_string(), "prefix-tree");
        assert_eq!(
            RefillStrategy::AutoSharedPrefix { decode_cost: 2.5 }.to_string(),
            "auto-shared-prefix(decode_cost=2.5)"
        );
    }

    #[test]
    fn the_previous_default_chooses_as_before() {
        // The rule of the default before the prefix tree: shared prefix iff
        // p + 2.5 * w * (t - p) < w * t (64 x 100 sharing 90: 1690 < 6400; sharing 40: 9640).
        let old = RefillStrategy::AutoSharedPrefix { decode_cost: 2.5 };
        let t = ModelTimings::default();
        assert_eq!(choose_path(old, &t, 64, 100, 90, 1.0), Path::SharedPrefix);
        assert_eq!(choose_path(old, &t, 64, 100, 40, 1.0), Path::Plain);
    }
}
