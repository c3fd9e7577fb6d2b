//! The ONNX Runtime implementation of [`SequenceModel`]: an exact KV cache over the exported
//! prefill/decode graph pair, with TT's context cropping.
//!
//! Beams are kept as *slots*: distinct beam states, each with one cache row. Several rows of
//! the batch may point at the same slot (after `reorder` with duplicates, or when siblings
//! sample the same token), so duplicates are never computed twice and `reorder` copies nothing;
//! the cache is gathered lazily, only when the next step needs a different set of slots.

mod advance;
pub(crate) mod files;
mod graph;
mod kv;
mod prefix_tree;
mod refill;
mod run;
mod runtime_env;
mod uncached;
mod version;
pub use version::runtime_version;

pub use refill::RefillStrategy;
pub use uncached::UncachedModel;

use crate::crop::window_start;
use crate::metadata::{load_err, ModelMetadata};
use crate::slots::{check_begin, check_finite, expand, Batch};
use crate::{Layout, Logits, ModelError, ModelTimings, SequenceModel, Token};
use kv::{KvCache, KvDims};
use ndarray::Array2;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How to run an exported model.
#[derive(Debug, Clone, PartialEq)]
pub struct OnnxOptions {
    /// Threads ONNX Runtime may use inside one operator. 2 was ~2x faster than 1 on an idle
    /// 2-core machine; with several processes per machine, 1 each can be better.
    pub intra_threads: usize,
    /// Whether idle intra-op threads spin waiting for work (ONNX Runtime's own default is on).
    /// Off by default: a planning step alternates between the prefill and decode sessions, whose
    /// spinning pools then compete for the cores; on the shared 2-core machine back-to-back
    /// bench runs gave 2.0-2.4 s per planning step with spinning off against 4.3-8.6 s on
    /// (`docs/model-performance.md`). Turn it on for latency on an otherwise idle machine.
    pub intra_spinning: bool,
    /// How cache re-fills after a crop are computed.
    pub refill: RefillStrategy,
    /// Compute identical beams (same history) once. Exact: identical inputs, identical logits.
    pub deduplicate: bool,
    /// Run the unbranched stretches of a prefix-tree re-fill as multi-token passes when the
    /// model has the extend graph (format 3); off, they run one cached step per token, as for a
    /// format 2 model. Exact either way (benchmarks compare the two).
    pub extend: bool,
    /// Check the graphs against the SHA-256 sums recorded in `model.json`.
    pub verify_checksums: bool,
}

impl Default for OnnxOptions {
    fn default() -> Self {
        Self {
            intra_threads: 2,
            intra_spinning: false,
            refill: RefillStrategy::default(),
            deduplicate: true,
            extend: true,
            verify_checksums: true,
        }
    }
}

/// Decoding state of the current batch: one cache row per slot, positions `0..len-start`
/// filled (`None` after a failed call).
type Beams = Batch<Option<KvCache>>;

/// A Trajectory Transformer exported to ONNX (`docs/model-format.md`), run by ONNX Runtime.
pub struct OnnxModel {
    meta: ModelMetadata,
    dir: PathBuf,
    hash: String,
    options: OnnxOptions,
    dims: KvDims,
    prefill: Session,
    decode: Session,
    /// The multi-token cached pass (format 3); `None` for format 2 models, whose re-fills then
    /// run their cached part one token at a time.
    extend: Option<Session>,
    beams: Option<Beams>,
    timings: ModelTimings,
}

impl std::fmt::Debug for OnnxModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxModel")
            .field("name", &self.meta.name)
            .field("dir", &self.dir)
            .field("hash", &self.hash)
            .field("options", &self.options)
            .finish()
    }
}

fn session(bytes: &[u8], path: &Path, options: &OnnxOptions) -> Result<Session, ModelError> {
    let env = runtime_env::environment()?;
    let fail =
        |e: &dyn std::fmt::Display| load_err(path, format!("ONNX Runtime rejected the graph: {e}"));
    Session::builder(env)
        .map_err(|e| fail(&e))?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(|e| fail(&e))?
        .with_intra_threads(options.intra_threads)
        .map_err(|e| fail(&e))?
        .with_intra_op_spinning(options.intra_spinning)
        .map_err(|e| fail(&e))?
        .commit_from_memory(bytes)
        .map_err(|e| fail(&e))
}

impl OnnxModel {
    /// Loads `dir` (`model.json`, `prefill.onnx`, `decode.onnx`, and `extend.onnx` from format
    /// 3 on), checks the metadata against the graphs' signatures and against one probe run of
    /// each graph, and hashes the files.
    pub fn load(dir: impl AsRef<Path>, options: OnnxOptions) -> Result<Self, ModelError> {
        let dir = dir.as_ref().to_path_buf();
        if options.intra_threads == 0 {
            return Err(ModelError::InvalidCall(
                "OnnxOptions::intra_threads must be >= 1".into(),
            ));
        }
        let files::ModelFiles {
            meta,
            prefill: pre,
            decode: dec,
            extend: ext,
            hash,
            ..
        } = files::read_model(&dir, options.verify_checksums)?;
        let prefill = session(&pre.bytes, &pre.path, &options)?;
        let decode = session(&dec.bytes, &dec.path, &options)?;
        let (i, o) = graph::prefill_ports(&meta);
        graph::check_signature(&prefill, &pre.path, &i, &o)?;
        let (i, o) = graph::decode_ports(&meta);
        graph::check_signature(&decode, &dec.path, &i, &o)?;
        let extend = match &ext {
            Some(g) => {
                let s = session(&g.bytes, &g.path, &options)?;
                let (i, o) = graph::extend_ports(&meta);
                graph::check_signature(&s, &g.path, &i, &o)?;
                Some(s)
            }
            None => None,
        };
        let dims = KvDims {
            layers: meta.n_layer,
            heads: meta.n_head,
            head_dim: meta.head_dim(),
        };
        let mut model = Self {
            meta,
            dir,
            hash,
            options,
            dims,
            prefill,
            decode,
            extend,
            beams: None,
            timings: ModelTimings::default(),
        };
        model.probe(&pre.path)?;
        if let Some(g) = &ext {
            model.probe_extend(&g.path)?;
        }
        model.timings = ModelTimings::default();
        tracing::debug!(name = %model.meta.name, hash = %model.hash, "loaded ONNX model");
        Ok(model)
    }

    /// The logits of a full forward pass over `window` and the cache after its first token
    /// alone, both with capacity `window.len()`: what the probes compare a cached pass with.
    fn probe_reference(
        &mut self,
        window: &[Token],
        path: &Path,
    ) -> Result<(Array2<f32>, KvCache), ModelError> {
        let v = self.meta.vocab_size;
        let wrap = |e: ModelError| load_err(path, format!("probe run failed: {e}"));
        let cap = window.len();
        let (full, _) = run::prefill(
            &mut self.prefill,
            &mut self.timings,
            self.dims,
            v,
            &[window],
            cap,
        )
        .map_err(wrap)?;
        let (_, head) = run::prefill(
            &mut self.prefill,
            &mut self.timings,
            self.dims,
            v,
            &[&window[..1]],
            cap,
        )
        .map_err(wrap)?;
        Ok((full, head))
    }

    /// Refuses a graph whose probe logits `got` differ from the full forward pass's `full`.
    fn check_probe(
        full: &Array2<f32>,
        got: &Array2<f32>,
        path: &Path,
        pair: &str,
    ) -> Result<(), ModelError> {
        let diff = max_abs_diff(full, got);
        if diff.is_nan() || diff > 1e-3 {
            return Err(load_err(
                path,
                format!(
                    "{pair} graphs disagree on a probe window (max |diff| {diff}): not one export"
                ),
            ));
        }
        Ok(())
    }

    /// Runs both graphs on a two-token window: catches metadata that disagrees with dynamic
    /// axes, and a prefill/decode pair that do not compute the same function.
    fn probe(&mut self, path: &Path) -> Result<(), ModelError> {
        let window: [Token; 2] = [0, 0];
        let (full, head) = self.probe_reference(&window, path)?;
        let v = self.meta.vocab_size;
        let (step, _) = run::decode(
            &mut self.decode,
            &mut self.timings,
            self.dims,
            v,
            head,
            &window[1..],
        )
        .map_err(|e| load_err(path, format!("probe run failed: {e}")))?;
        Self::check_probe(&full, &step, path, "prefill and decode")
    }

    /// Runs the extend graph on a three-token window (one token prefilled, two extended): a
    /// graph that disagrees with the full forward pass is not this model's extend graph.
    fn probe_extend(&mut self, path: &Path) -> Result<(), ModelError> {
        let window: [Token; 3] = [0, 0, 0];
        let (full, head) = self.probe_reference(&window, path)?;
        let v = self.meta.vocab_size;
        let extend = self
            .extend
            .as_mut()
            .expect("probe_extend is called for models with an extend graph");
        let (ext, _) = run::extend(
            extend,
            &mut self.timings,
            self.dims,
            v,
            head,
            &[&window[1..]],
        )
        .map_err(|e| load_err(path, format!("probe run failed: {e}")))?;
        Self::check_probe(&full, &ext, path, "extend and prefill")
    }

    /// Whether the model has the multi-token cached pass (format 3), which re-fills use for
    /// the unbranched stretches of their prefix tree (unless [`OnnxOptions::extend`] is off).
    pub fn has_extend(&self) -> bool {
        self.extend.is_some()
    }

    /// Turns the use of the extend graph in re-fills on or off (exact either way).
    pub fn set_extend(&mut self, on: bool) {
        self.options.extend = on;
    }

    /// The metadata read from `model.json`.
    pub fn metadata(&self) -> &ModelMetadata {
        &self.meta
    }

    /// SHA-256 over `model.json` and both graphs, recorded with results for provenance.
    pub fn model_hash(&self) -> &str {
        &self.hash
    }

    /// The directory the model was loaded from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The options the model runs with.
    pub fn options(&self) -> &OnnxOptions {
        &self.options
    }

    /// Changes how re-fills are computed (all strategies are exact; benchmarks compare them).
    pub fn set_refill_strategy(&mut self, strategy: RefillStrategy) {
        self.options.refill = strategy;
    }

    /// Turns deduplication of identical beams on or off (exact either way).
    pub fn set_deduplicate(&mut self, on: bool) {
        self.options.deduplicate = on;
    }

    /// Zeroes the counters reported by [`SequenceModel::timings`].
    pub fn reset_timings(&mut self) {
        self.timings = ModelTimings::default();
    }

    /// Full-window forward pass without any cache: next-token logits at every position of each
    /// window, `[W][T][V+1]`. This is TT's own way of computing logits, the reference the cached
    /// path is tested against. Windows must have equal lengths `<= block_size`.
    pub fn forward_windows(
        &mut self,
        windows: &[&[Token]],
    ) -> Result<Vec<Array2<f32>>, ModelError> {
        let Some(first) = windows.first() else {
            return Ok(Vec::new());
        };
        let t = first.len();
        if t == 0 || t > self.meta.block_size || windows.iter().any(|w| w.len() != t) {
            return Err(ModelError::InvalidCall(format!(
                "forward_windows needs equal, non-empty window lengths <= block_size {}",
                self.meta.block_size
            )));
        }
        for (row, w) in windows.iter().enumerate() {
            self.check_tokens(row, w)?;
        }
        let v1 = self.meta.vocab_size + 1;
        let mut flat = Vec::with_capacity(windows.len() * t);
        for w in windows {
            flat.extend(w.iter().map(|&x| i64::from(x)));
        }
        let tokens = ort::value::Tensor::from_array((vec![windows.len() as i64, t as i64], flat))
            .map_err(|e| kv::runtime("creating the prefill input", e))?;
        let started = Instant::now();
        let out = self
            .prefill
            .run(ort::inputs!["tokens" => tokens])
            .map_err(|e| kv::runtime("prefill", e))?;
        let spent = started.elapsed();
        self.timings.runtime += spent;
        self.timings.prefill_time += spent;
        self.timings.prefill_runs += 1;
        self.timings.prefill_tokens += (windows.len() * t) as u64;
        self.timings.prefill_attended += (windows.len() * t * (t + 1) / 2) as u64;
        let (shape, data) = out["logits"]
            .try_extract_tensor::<f32>()
            .map_err(|e| kv::runtime("reading prefill logits", e))?;
        if shape[..] != [windows.len() as i64, t as i64, v1 as i64] {
            return Err(ModelError::Runtime(format!(
                "prefill logits have shape {:?}",
                &shape[..]
            )));
        }
        let per = t * v1;
        let mut result = Vec::with_capacity(windows.len());
        for r in 0..windows.len() {
            let a = Array2::from_shape_vec((t, v1), data[r * per..(r + 1) * per].to_vec())
                .map_err(|e| kv::runtime("prefill logits", e))?;
            check_finite(&a)?;
            result.push(a);
        }
        Ok(result)
    }

    fn check_tokens(&self, row: usize, tokens: &[Token]) -> Result<(), ModelError> {
        let max = self.meta.vocab_size as Token;
        match tokens.iter().find(|&&t| t > max) {
            Some(&token) => Err(ModelError::TokenOutOfRange { row, token, max }),
            None => Ok(()),
        }
    }

    fn finish(&mut self, called: Instant, runtime_before: std::time::Duration) {
        let spent = called.elapsed();
        let in_runtime = self.timings.runtime - runtime_before;
        self.timings.host += spent.saturating_sub(in_runtime);
    }
}

fn max_abs_diff(a: &Array2<f32>, b: &Array2<f32>) -> f32 {
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
}

impl SequenceModel for OnnxModel {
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
        let d = self.meta.transition_dim;
        check_begin(&self.meta, prefix, rows, max_window)?;
        self.check_tokens(0, prefix)?;
        self.beams = None;
        let start = window_start(prefix.len(), max_window, d);
        let window = &prefix[start..];
        let (logits, cache) = run::prefill(
            &mut self.prefill,
            &mut self.timings,
            self.dims,
            self.meta.vocab_size,
            &[window],
            max_window,
        )?;
        check_finite(&logits)?;
        self.beams = Some(Beams {
            max_window,
            start,
            slot_hist: vec![prefix.to_vec()],
            row_slot: vec![0; rows],
            cache: Some(cache),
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
