//! The native implementation of [`SequenceModel`]: the Trajectory Transformer computed in Rust
//! from a format 4 model's weights, with the beams' keys and values kept as a tree of shared
//! segments ([`tree`]) and the attention reading each shared segment once for all the beams
//! below it ([`forward`]). Exact to TT's full-window forward pass up to the order of float
//! sums, as the ONNX path is. Its numbers depend neither on the thread count (each row is
//! computed the same way in any part of a pass) nor on the CPU (the kernels' AVX2/FMA and plain
//! code give the same bits); `tests/native_parity.rs` checks both.

mod attend;
mod forward;
mod gemm;
mod tree;
mod weights;

use crate::crop::window_start;
use crate::metadata::{load_err, ModelMetadata};
use crate::onnx::files;
use crate::slots::{
    at_row, check_begin, check_finite, checked_picks, expand, merge_equal_histories, Batch,
    NewSlots,
};
use crate::{Layout, Logits, ModelError, ModelTimings, SequenceModel, Token};
use forward::{Counts, Dims, Item};
use ndarray::Array2;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tree::Tree;
use weights::Weights;

/// How to run a model natively.
#[derive(Debug, Clone, PartialEq)]
pub struct NativeOptions {
    /// Threads one pass may use (its items split into parts of about equal rows). The
    /// numbers are the same for every thread count: each row is computed the same way in any
    /// part (`tests/native_parity.rs` checks 1 against 2 bit for bit).
    pub threads: usize,
    /// Compute identical beams (same history) once. Exact: identical inputs, identical logits.
    pub deduplicate: bool,
    /// Check the files against the SHA-256 sums recorded in `model.json`.
    pub verify_checksums: bool,
    /// Run the kernels' plain code even where the CPU has AVX2 and FMA: the same bits, several
    /// times slower. For checking that a result does not depend on the CPU
    /// (`tests/native_parity.rs` compares the two bit for bit).
    pub plain_kernels: bool,
}

impl Default for NativeOptions {
    fn default() -> Self {
        Self {
            threads: 2,
            deduplicate: true,
            verify_checksums: true,
            plain_kernels: false,
        }
    }
}

/// Decoding state of the current batch: the leaf segment of each slot.
type Beams = Batch<Vec<usize>>;

/// A format 4 Trajectory Transformer (`docs/model-format.md`) computed natively.
pub struct NativeModel {
    meta: ModelMetadata,
    dir: PathBuf,
    hash: String,
    options: NativeOptions,
    weights: Weights,
    /// The pool of `options.threads - 1` workers beside the calling thread, which computes a
    /// part of every pass itself (`None` for one thread: passes run inline).
    pool: Option<rayon::ThreadPool>,
    tree: Tree,
    beams: Option<Beams>,
    timings: ModelTimings,
}

impl std::fmt::Debug for NativeModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NativeModel")
            .field("name", &self.meta.name)
            .field("dir", &self.dir)
            .field("hash", &self.hash)
            .field("options", &self.options)
            .finish()
    }
}

impl NativeModel {
    /// Loads `dir` (`model.json` and `weights.safetensors`; the graphs are read for the
    /// model hash, which is the same as [`crate::OnnxModel`]'s for the same directory).
    /// Formats before 4 have no weights file and are refused with an error saying so.
    pub fn load(dir: impl AsRef<Path>, options: NativeOptions) -> Result<Self, ModelError> {
        let dir = dir.as_ref().to_path_buf();
        if options.threads == 0 {
            return Err(ModelError::InvalidCall(
                "NativeOptions::threads must be >= 1".into(),
            ));
        }
        let files::ModelFiles {
            meta,
            weights,
            hash,
            ..
        } = files::read_model(&dir, options.verify_checksums)?;
        let Some(wbytes) = weights else {
            return Err(load_err(
                &dir.join("model.json"),
                format!(
                    "format {} has no weights file, which the native path computes from; add it \
                     with python -m tt.export --model DIR --add-weights (format 3, graphs kept) \
                     or re-export it, or run it with ONNX Runtime",
                    meta.format_version
                ),
            ));
        };
        let weights = Weights::parse(&wbytes.bytes, &wbytes.path, &meta)?;
        let pool = if options.threads > 1 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(options.threads - 1)
                .build()
                .map_err(|e| ModelError::Runtime(format!("starting the native threads: {e}")))?;
            Some(pool)
        } else {
            None
        };
        Ok(Self {
            pool,
            tree: Tree::new(meta.n_layer),
            meta,
            dir,
            hash,
            options,
            weights,
            beams: None,
            timings: ModelTimings::default(),
        })
    }

    /// The metadata read from `model.json`.
    pub fn metadata(&self) -> &ModelMetadata {
        &self.meta
    }

    /// SHA-256 over `model.json`, the graphs and the weights (provenance for results).
    pub fn model_hash(&self) -> &str {
        &self.hash
    }

    /// The directory the model was loaded from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The options the model runs with.
    pub fn options(&self) -> &NativeOptions {
        &self.options
    }

    /// Zeroes the counters reported by [`SequenceModel::timings`].
    pub fn reset_timings(&mut self) {
        self.timings = ModelTimings::default();
    }

    fn dims(&self) -> Dims {
        Dims {
            vocab: self.meta.vocab_size,
            transition: self.meta.transition_dim,
            heads: self.meta.n_head,
            embd: self.meta.n_embd,
            fma: !self.options.plain_kernels && cpu_has_fma(),
        }
    }

    /// Runs `items` and books the time and work as a re-fill (`refill`) or a cached step.
    fn run(&mut self, items: &[Item], refill: bool) -> Array2<f32> {
        let started = Instant::now();
        let mut c = Counts::default();
        let dims = self.dims();
        let pool = self.pool.as_ref();
        let logits = forward::forward(pool, &self.weights, dims, &mut self.tree, items, &mut c);
        let spent = started.elapsed();
        let t = &mut self.timings;
        t.runtime += spent;
        if refill {
            t.prefill_time += spent;
            t.prefill_runs += 1;
            t.prefill_tokens += c.rows;
            t.prefill_attended += c.attended;
        } else {
            t.decode_time += spent;
            t.decode_runs += 1;
            t.decode_rows += c.rows;
            t.decode_attended += c.attended;
        }
        t.cache_positions_read += c.positions_read;
        logits
    }

    /// The tree of `windows` (the slots' windows after a crop), computed wave by wave; the
    /// logits after each window and its leaf segment.
    fn refill(&mut self, windows: &[&[Token]]) -> (Array2<f32>, Vec<usize>) {
        let built = self.tree.build(windows);
        let mut leaf_logits: HashMap<usize, usize> = HashMap::new();
        let mut rows: Vec<Array2<f32>> = Vec::new();
        for wave in &built.waves {
            let items: Vec<Item> = wave
                .iter()
                .map(|&seg| Item {
                    seg,
                    start: 0,
                    logits: self.tree.segs[seg].children == 0,
                })
                .collect();
            let logits = self.run(&items, true);
            for (r, it) in items.iter().filter(|it| it.logits).enumerate() {
                leaf_logits.insert(it.seg, rows.len());
                rows.push(logits.slice(ndarray::s![r..r + 1, ..]).to_owned());
            }
        }
        let views: Vec<_> = built
            .leaf_of_window
            .iter()
            .map(|leaf| rows[leaf_logits[leaf]].view())
            .collect();
        let logits = ndarray::concatenate(ndarray::Axis(0), &views).expect("equal widths");
        self.timings.refills += 1;
        (logits, built.leaf_of_window)
    }

    /// One cached step: each new slot's token appended to its parent's leaf segment when it is
    /// the only continuation, or as a new one-token segment below it otherwise.
    fn decode(
        &mut self,
        parent_seg: &[usize],
        slots: &NewSlots,
        position: usize,
    ) -> (Array2<f32>, Vec<usize>) {
        let mut continuations: HashMap<usize, usize> = HashMap::new();
        for &s in parent_seg {
            *continuations.entry(s).or_default() += 1;
        }
        let mut items = Vec::with_capacity(slots.tokens.len());
        let mut segs = Vec::with_capacity(slots.tokens.len());
        for (&ps, &tok) in parent_seg.iter().zip(&slots.tokens) {
            let leaf = &mut self.tree.segs[ps];
            let item = if continuations[&ps] == 1 && leaf.children == 0 {
                leaf.tokens.push(tok);
                Item {
                    seg: ps,
                    start: leaf.tokens.len() - 1,
                    logits: true,
                }
            } else {
                let seg = self.tree.add(Some(ps), position, vec![tok]);
                Item {
                    seg,
                    start: 0,
                    logits: true,
                }
            };
            segs.push(item.seg);
            items.push(item);
        }
        (self.run(&items, false), segs)
    }

    fn advance(&mut self, tokens: &[Token], keep: Option<&[usize]>) -> Result<Logits, ModelError> {
        let called = Instant::now();
        let before = self.timings.runtime;
        let picks = checked_picks(self.rows(), self.meta.vocab_size, tokens, keep)?;
        self.timings.requested_rows += picks.len() as u64;
        let mut beams = self.beams.take().ok_or_else(|| {
            ModelError::InvalidCall("step before begin or after a failed call".into())
        })?;
        let mut slots = NewSlots::of(&beams.row_slot, &picks, tokens, self.options.deduplicate);
        let parent_seg: Vec<usize> = slots.parents.iter().map(|&p| beams.cache[p]).collect();
        let mut hist = slots.histories(&mut beams.slot_hist);
        let len = hist[0].len();
        let start = window_start(len, beams.max_window, self.meta.transition_dim);
        let (logits, slot_seg) = if start == beams.start {
            self.decode(&parent_seg, &slots, len - 1 - start)
        } else {
            if self.options.deduplicate {
                hist = merge_equal_histories(hist, &mut slots.row_slot);
            }
            let windows: Vec<&[Token]> = hist.iter().map(|h| &h[start..]).collect();
            self.refill(&windows)
        };
        check_finite(&logits).map_err(|e| at_row(e, &slots.row_slot))?;
        let out = expand(&logits, &slots.row_slot);
        self.beams = Some(Beams {
            max_window: beams.max_window,
            start,
            slot_hist: hist,
            row_slot: slots.row_slot,
            cache: slot_seg,
        });
        self.finish(called, before);
        Ok(out)
    }

    fn finish(&mut self, called: Instant, runtime_before: std::time::Duration) {
        let in_runtime = self.timings.runtime - runtime_before;
        self.timings.host += called.elapsed().saturating_sub(in_runtime);
    }
}

/// `n` numbers in [-1, 1) from a linear congruential generator seeded with `seed` (the
/// kernels' unit tests).
#[cfg(test)]
pub(crate) fn uniform(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Which code of the kernels a [`NativeModel`] runs on this CPU with `options`: `"avx2+fma"` or
/// `"plain"`. Both give the same bits; provenance records it.
pub fn native_kernels(options: &NativeOptions) -> &'static str {
    if !options.plain_kernels && cpu_has_fma() {
        "avx2+fma"
    } else {
        "plain"
    }
}

/// Whether the CPU runs the kernels' AVX2/FMA instructions.
fn cpu_has_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        attend::fma_available()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

impl SequenceModel for NativeModel {
    fn layout(&self) -> Layout {
        self.meta.layout()
    }

    fn begin(
        &mut self,
        prefix: &[Token],
        rows: usize,
        max_window: usize,
    ) -> Result<Logits, ModelError> {
        let called = Instant::now();
        let before = self.timings.runtime;
        check_begin(&self.meta, prefix, rows, max_window)?;
        self.beams = None;
        let start = window_start(prefix.len(), max_window, self.meta.transition_dim);
        let (logits, slot_seg) = self.refill(&[&prefix[start..]]);
        check_finite(&logits)?;
        self.beams = Some(Beams {
            max_window,
            start,
            slot_hist: vec![prefix.to_vec()],
            row_slot: vec![0; rows],
            cache: slot_seg,
        });
        let out = expand(&logits, &vec![0; rows]);
        self.finish(called, before);
        Ok(out)
    }

    fn step(&mut self, tokens: &[Token]) -> Result<Logits, ModelError> {
        self.advance(tokens, None)
    }

    fn step_and_reorder(
        &mut self,
        tokens: &[Token],
        parents: &[usize],
    ) -> Result<Logits, ModelError> {
        self.advance(tokens, Some(parents))
    }

    fn reorder(&mut self, parents: &[usize]) -> Result<(), ModelError> {
        self.beams
            .as_mut()
            .ok_or_else(|| ModelError::InvalidCall("reorder before begin".into()))?
            .reorder(parents)
    }

    fn rows(&self) -> usize {
        self.beams.as_ref().map_or(0, Batch::rows)
    }

    fn history(&self, row: usize) -> &[Token] {
        self.beams.as_ref().map_or(&[], |b| b.history(row))
    }

    fn timings(&self) -> ModelTimings {
        self.timings
    }
}
