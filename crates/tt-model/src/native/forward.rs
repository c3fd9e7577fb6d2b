//! The Trajectory Transformer's forward pass over new tokens of the segment tree, with the
//! attention read per segment: the keys and values of a segment that several queries share
//! are read once for all of them (tree or cascade attention), rather than once per beam.
//!
//! The arithmetic is TT's (`models/tt/model.py`): pre-LayerNorm blocks, causal attention in
//! which no position attends to a value token, exact (erf) GELU, final LayerNorm and the
//! per-position head. Only the order of float sums differs from the exported graphs.
//!
//! A pass's items are independent (each reads only segments computed before the pass, and its
//! own tokens), so a pass splits its items over the threads, each part running every layer on
//! its own rows. Each row is computed the same way whatever part it is in, so the numbers do
//! not depend on the number of threads.

use super::tree::Tree;
use super::weights::{Linear, Norm, Weights};
use crate::Token;
use ndarray::linalg::general_mat_mul;
use ndarray::{s, Array2, ArrayView2, ArrayViewMut2};
use rayon::prelude::*;
use std::ops::Range;

/// The sizes the pass needs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dims {
    pub vocab: usize,
    pub transition: usize,
    pub heads: usize,
    pub embd: usize,
}

/// New tokens of one segment: its tokens `start..` have no keys and values yet.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Item {
    pub seg: usize,
    pub start: usize,
    /// Whether the caller wants the logits after the segment's last token.
    pub logits: bool,
}

/// Work counters of one pass.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Counts {
    /// Row-tokens computed.
    pub rows: u64,
    /// Positions the rows attended to, summed.
    pub attended: u64,
    /// Cached positions read from memory: once per segment and part for all the rows below it.
    pub positions_read: u64,
}

impl Counts {
    fn add(&mut self, o: Counts) {
        self.rows += o.rows;
        self.attended += o.attended;
        self.positions_read += o.positions_read;
    }
}

const LN_EPS: f32 = 1e-5;

/// Rows of an attention read below which it runs as dot products rather than a matrix product
/// (whose packing costs more than it saves for a row or two). The two round differently, so
/// the choice counts the readers of the whole pass: it depends on the tree, never on how the
/// pass is split over threads.
const GEMM_MIN_ROWS: usize = 4;

/// Rows per part below which a pass is not split.
const MIN_ROWS_PER_PART: usize = 16;

fn layer_norm(x: &Array2<f32>, n: &Norm) -> Array2<f32> {
    let mut out = x.clone();
    let e = x.ncols();
    for row in out
        .as_slice_mut()
        .expect("standard layout")
        .chunks_exact_mut(e)
    {
        let mean = lane_sum(row.iter().copied()) / e as f32;
        let var = lane_sum(row.iter().map(|v| (v - mean) * (v - mean))) / e as f32;
        let inv = 1.0 / (var + LN_EPS).sqrt();
        for ((v, w), b) in row.iter_mut().zip(&n.weight).zip(&n.bias) {
            *v = (*v - mean) * inv * w + b;
        }
    }
    out
}

/// `sum(values)` in eight interleaved partial sums, added up in a fixed order at the end: the
/// same order wherever a row is computed, and eight independent chains instead of one that
/// waits on every addition (a LayerNorm row's sums were latency-bound).
#[inline]
fn lane_sum(values: impl Iterator<Item = f32>) -> f32 {
    let mut acc = [0.0f32; 8];
    for (i, v) in values.enumerate() {
        acc[i % 8] += v;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// `erf(x)` as a rational function of `x` on [-4, 4] (outside, erf is ±1 in f32), the form
/// Eigen and XLA evaluate it in: a few multiplies and adds that the compiler vectorises (plain
/// operations: `mul_add` is a library call without FMA in the target features), within
/// 5e-7 of `libm::erff` (4 ulp at 1; tested below), where a call to `erff` per element cost as much as a
/// fifth of the products of a one-token step.
fn erf(x: f32) -> f32 {
    let x = x.clamp(-4.0, 4.0);
    let x2 = x * x;
    let mut p = x2 * -2.726_142_3e-10 + 2.770_681_4e-8;
    p = x2 * p + -2.101_024e-6;
    p = x2 * p + -5.692_506_4e-5;
    p = x2 * p + -7.349_906_3e-4;
    p = x2 * p + -2.954_6e-3;
    p = x2 * p + -1.609_603_3e-2;
    let mut q = x2 * -1.456_607_2e-5 + -2.133_740_6e-4;
    q = x2 * q + -1.682_827e-3;
    q = x2 * q + -7.373_329_4e-3;
    q = x2 * q + -1.426_474e-2;
    x * p / q
}

/// `x W^T + b`, optionally followed by TT's exact GELU.
///
/// The output starts as the bias and the product is added to it (`C = A B + 1 * C`), which
/// spares zeroing the output and a separate pass for the bias. Where the product's inner
/// dimension fits one of `matrixmultiply`'s blocks (256 for `f32`: every layer of a 64-wide
/// model) each entry is the rounded product plus the bias, rounded: the bits of adding the bias
/// afterwards. Past it, the bias joins the first block's partial sum, another rounding order.
fn linear(x: ArrayView2<f32>, l: &Linear, gelu: bool) -> Array2<f32> {
    let out = l.weight_t.ncols();
    let mut init = Vec::with_capacity(x.nrows() * out);
    for _ in 0..x.nrows() {
        init.extend_from_slice(&l.bias);
    }
    let mut y = Array2::from_shape_vec((x.nrows(), out), init).expect("rows x outputs");
    general_mat_mul(1.0, &x, &l.weight_t, 1.0, &mut y);
    let data = y.as_slice_mut().expect("standard layout");
    if gelu {
        data.iter_mut()
            .for_each(|v| *v = 0.5 * *v * (1.0 + erf(*v * std::f32::consts::FRAC_1_SQRT_2)));
    }
    y
}

/// `sum a[i] b[i]` in eight lanes, so that the compiler vectorises it.
fn dot(a: &[f32], b: ndarray::ArrayView1<f32>) -> f32 {
    let b = b.to_slice().expect("a key row is contiguous");
    let mut acc = [0.0f32; 8];
    let (ac, ar) = a.split_at(a.len() / 8 * 8);
    let (bc, br) = b.split_at(ac.len());
    for (x, y) in ac.chunks_exact(8).zip(bc.chunks_exact(8)) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f32 = ar.iter().zip(br).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

/// The rows of a part: for every new token its item and window position; item `i`'s rows
/// are `first[i]..first[i + 1]`.
struct Rows {
    pos: Vec<usize>,
    first: Vec<usize>,
}

fn rows_of(tree: &Tree, items: &[Item]) -> Rows {
    let mut r = Rows {
        pos: Vec::new(),
        first: Vec::with_capacity(items.len() + 1),
    };
    for it in items {
        r.first.push(r.pos.len());
        let seg = &tree.segs[it.seg];
        r.pos
            .extend((it.start..seg.tokens.len()).map(|j| seg.pos0 + j));
    }
    r.first.push(r.pos.len());
    r
}

fn embed(w: &Weights, d: Dims, tree: &Tree, items: &[Item], rows: &Rows) -> Array2<f32> {
    let mut x = Array2::zeros((rows.pos.len(), d.embd));
    for (i, it) in items.iter().enumerate() {
        let seg = &tree.segs[it.seg];
        for n in rows.first[i]..rows.first[i + 1] {
            let p = rows.pos[n];
            let tok: Token = seg.tokens[p - seg.pos0];
            let idx = if tok as usize == d.vocab {
                d.vocab * d.transition
            } else {
                tok as usize + (p % d.transition) * d.vocab
            };
            let mut row = x.row_mut(n);
            row.assign(&w.tok_emb.row(idx));
            row += &w.pos_emb.row(p);
        }
    }
    x
}

/// Where an entry's keys and values are: a segment computed before the pass, or the part's own
/// new rows (`base` is the part row of the entry's first position).
#[derive(Clone, Copy)]
enum Source {
    Tree { seg: usize },
    New { base: usize },
}

/// The reads of a part's attention, in the order its sums run: every segment computed before
/// the pass once with the rows of all items below it (root first), then each item's own new
/// rows. A segment's keys and values are read once per entry, whatever its number of rows.
struct Plan {
    entries: Vec<Entry>,
}

/// One read of a plan.
struct Entry {
    src: Source,
    /// The window positions read.
    span: Range<usize>,
    /// The part's rows that read them.
    rows: Vec<usize>,
    /// Whether it runs as a matrix product (decided by all the pass's readers, not the
    /// part's: [`readers`]).
    gemm: bool,
}

/// Rows of the whole pass (all parts) that read each segment computed before it, by segment.
fn readers(tree: &Tree, items: &[Item]) -> Vec<usize> {
    let mut r = vec![0; tree.segs.len()];
    for it in items {
        let n = tree.segs[it.seg].tokens.len() - it.start;
        for a in tree.above(it.seg) {
            r[a] += n;
        }
        if it.start > 0 {
            r[it.seg] += n;
        }
    }
    r
}

fn plan(tree: &Tree, items: &[Item], rows: &Rows, readers: &[usize]) -> Plan {
    // entry of each segment read, `usize::MAX` for none yet
    let mut slot = vec![usize::MAX; tree.segs.len()];
    let mut shared: Vec<Entry> = Vec::new();
    let mut read = |seg: usize, span: Range<usize>, mine: Range<usize>| {
        if slot[seg] == usize::MAX {
            slot[seg] = shared.len();
            shared.push(Entry {
                src: Source::Tree { seg },
                span,
                rows: Vec::new(),
                gemm: readers[seg] >= GEMM_MIN_ROWS,
            });
        }
        shared[slot[seg]].rows.extend(mine);
    };
    let mut own = Vec::with_capacity(items.len());
    for (i, it) in items.iter().enumerate() {
        let mine = rows.first[i]..rows.first[i + 1];
        let sg = &tree.segs[it.seg];
        for a in tree.above(it.seg) {
            let s = &tree.segs[a];
            read(a, s.pos0..s.pos0 + s.tokens.len(), mine.clone());
        }
        if it.start > 0 {
            // the item's segment had tokens before this pass: a private prefix of its rows
            read(it.seg, sg.pos0..sg.pos0 + it.start, mine.clone());
        }
        let from = sg.pos0 + it.start;
        own.push(Entry {
            src: Source::New { base: mine.start },
            span: from..from + mine.len(),
            gemm: mine.len() >= GEMM_MIN_ROWS,
            rows: mine.collect(),
        });
    }
    // root first: a row's sums run over its chain in the order of positions
    shared.sort_by_key(|en| match en.src {
        Source::Tree { seg } => (en.span.start, seg),
        Source::New { .. } => unreachable!("only segments computed before the pass"),
    });
    shared.extend(own);
    Plan { entries: shared }
}

/// One part's attention for one layer: scores of every row against every position of its
/// chain, a softmax over the allowed ones (causal, no value token), and the weighted values.
struct Attention<'a> {
    d: Dims,
    tree: &'a Tree,
    layer: usize,
    rows: &'a Rows,
    plan: &'a Plan,
    /// This layer's `[rows, 3E]` queries, keys and values of the part's rows.
    qkv: &'a Array2<f32>,
    /// Width of a row's score buffer per head (largest position + 1).
    width: usize,
    /// Whether a row may attend to each window position `0..width` (not a value token).
    mask: &'a [bool],
}

impl Attention<'_> {
    /// The keys (`value` false) or values of `src` at the window positions `span`, `[len, E]`.
    fn block(&self, src: Source, span: &Range<usize>, value: bool) -> ArrayView2<'_, f32> {
        let e = self.d.embd;
        match src {
            Source::Tree { seg } => {
                let sg = &self.tree.segs[seg];
                let buf = if value {
                    &sg.values[self.layer]
                } else {
                    &sg.keys[self.layer]
                };
                let from = (span.start - sg.pos0) * e;
                ArrayView2::from_shape((span.len(), e), &buf[from..from + span.len() * e])
                    .expect("segment span")
            }
            Source::New { base } => {
                let off = if value { 2 * e } else { e };
                self.qkv.slice(s![base..base + span.len(), off..off + e])
            }
        }
    }

    fn run(&self, counts: &mut Counts) -> Array2<f32> {
        let (h_n, e) = (self.d.heads, self.d.embd);
        let hd = e / h_n;
        let n_rows = self.rows.pos.len();
        let scale = 1.0 / (hd as f32).sqrt();
        let stride = h_n * self.width;
        if self.layer == 0 {
            for en in &self.plan.entries {
                if let Source::Tree { .. } = en.src {
                    counts.positions_read += en.span.len() as u64;
                }
            }
            counts.attended += self.rows.pos.iter().map(|&p| (p + 1) as u64).sum::<u64>();
        }
        // Scores: per entry and head, the rows' queries against the entry's keys in one
        // product (a shared segment's keys are read once for all its rows). Positions a row
        // may not attend to are written too and dropped by the softmax.
        let mut probs = vec![0.0f32; n_rows * stride];
        let (mut a_buf, mut c_buf) = (Vec::new(), Vec::new());
        for Entry {
            src,
            span,
            rows,
            gemm,
        } in &self.plan.entries
        {
            let (g, len) = (rows.len(), span.len());
            let keys = self.block(*src, span, false);
            for h in 0..h_n {
                let k = keys.slice(s![.., h * hd..(h + 1) * hd]);
                if !gemm {
                    // a private segment: one row's dot products, no product set-up
                    for &n in rows {
                        let q = self.qkv.row(n);
                        let q = &q.to_slice().expect("standard layout")[h * hd..][..hd];
                        let out = &mut probs[n * stride + h * self.width + span.start..][..len];
                        for (o, kr) in out.iter_mut().zip(k.outer_iter()) {
                            *o = dot(q, kr) * scale;
                        }
                    }
                    continue;
                }
                a_buf.clear();
                for &n in rows {
                    let q = self.qkv.row(n);
                    a_buf
                        .extend_from_slice(&q.to_slice().expect("standard layout")[h * hd..][..hd]);
                }
                c_buf.resize(g * len, 0.0);
                let q = ArrayView2::from_shape((g, hd), &a_buf[..]).expect("queries");
                let mut c = ArrayViewMut2::from_shape((g, len), &mut c_buf[..]).expect("scores");
                general_mat_mul(scale, &q, &k.t(), 0.0, &mut c);
                for (i, &n) in rows.iter().enumerate() {
                    probs[n * stride + h * self.width + span.start..][..len]
                        .copy_from_slice(&c_buf[i * len..(i + 1) * len]);
                }
            }
        }
        for (n, &pn) in self.rows.pos.iter().enumerate() {
            for h in 0..h_n {
                let row = &mut probs[n * stride + h * self.width..][..=pn];
                let mask = &self.mask[..=pn];
                let max = row
                    .iter()
                    .zip(mask)
                    .filter(|(_, &m)| m)
                    .fold(f32::NEG_INFINITY, |a, (&v, _)| a.max(v));
                let mut sum = 0.0f32;
                for (v, &m) in row.iter_mut().zip(mask) {
                    *v = if m { (*v - max).exp() } else { 0.0 };
                    sum += *v;
                }
                let inv = 1.0 / sum;
                row.iter_mut().for_each(|v| *v *= inv);
            }
        }
        // Values: per entry and head, the rows' probabilities times the entry's values, added
        // to the rows' outputs in plan order.
        let mut y = Array2::<f32>::zeros((n_rows, e));
        for Entry {
            src,
            span,
            rows,
            gemm,
        } in &self.plan.entries
        {
            let (g, len) = (rows.len(), span.len());
            let values = self.block(*src, span, true);
            for h in 0..h_n {
                let v = values.slice(s![.., h * hd..(h + 1) * hd]);
                if !gemm {
                    for &n in rows {
                        let pr = &probs[n * stride + h * self.width + span.start..][..len];
                        let keep = (self.rows.pos[n] + 1).saturating_sub(span.start).min(len);
                        let mut out = y.row_mut(n);
                        let dst = &mut out.as_slice_mut().expect("standard layout")[h * hd..][..hd];
                        for (&w, vr) in pr[..keep].iter().zip(v.outer_iter()) {
                            let vr = vr.to_slice().expect("a value row is contiguous");
                            dst.iter_mut().zip(vr).for_each(|(o, x)| *o += w * x);
                        }
                    }
                    continue;
                }
                a_buf.clear();
                for &n in rows {
                    let pr = &probs[n * stride + h * self.width + span.start..][..len];
                    // causal: a row never reads its item's later positions
                    let keep = (self.rows.pos[n] + 1).saturating_sub(span.start).min(len);
                    a_buf.extend_from_slice(&pr[..keep]);
                    a_buf.resize(a_buf.len() + len - keep, 0.0);
                }
                c_buf.resize(g * hd, 0.0);
                let pr = ArrayView2::from_shape((g, len), &a_buf[..]).expect("probabilities");
                let mut c = ArrayViewMut2::from_shape((g, hd), &mut c_buf[..]).expect("outputs");
                general_mat_mul(1.0, &pr, &v, 0.0, &mut c);
                for (i, &n) in rows.iter().enumerate() {
                    let mut out = y.row_mut(n);
                    let dst = &mut out.as_slice_mut().expect("standard layout")[h * hd..][..hd];
                    dst.iter_mut()
                        .zip(&c_buf[i * hd..(i + 1) * hd])
                        .for_each(|(o, x)| *o += x);
                }
            }
        }
        y
    }
}

/// What a part computed: its rows' queries, keys and values per layer (`[rows, 3E]` each; the
/// keys and values go into the tree), the logits it was asked for, and its counters.
struct PartOut {
    qkv: Vec<Array2<f32>>,
    logits: Array2<f32>,
    counts: Counts,
}

/// Every layer for the rows of `items`, reading the tree only.
fn run_part(w: &Weights, d: Dims, tree: &Tree, items: &[Item], readers: &[usize]) -> PartOut {
    let rows = rows_of(tree, items);
    let mut counts = Counts {
        rows: rows.pos.len() as u64,
        ..Counts::default()
    };
    let width = rows.pos.iter().max().map_or(0, |p| p + 1);
    let plan = plan(tree, items, &rows, readers);
    let mask: Vec<bool> = (0..width)
        .map(|p| p % d.transition != d.transition - 1)
        .collect();
    let mut x = embed(w, d, tree, items, &rows);
    let mut kept = Vec::with_capacity(w.blocks.len());
    for (layer, b) in w.blocks.iter().enumerate() {
        let qkv = linear(layer_norm(&x, &b.ln1).view(), &b.qkv, false);
        let att = Attention {
            d,
            tree,
            layer,
            rows: &rows,
            plan: &plan,
            qkv: &qkv,
            width,
            mask: &mask,
        };
        let y = att.run(&mut counts);
        kept.push(qkv);
        x += &linear(y.view(), &b.proj, false);
        let m = linear(layer_norm(&x, &b.ln2).view(), &b.fc, true);
        x += &linear(m.view(), &b.out, false);
    }
    let wanted: Vec<usize> = items
        .iter()
        .enumerate()
        .filter(|(_, it)| it.logits)
        .map(|(i, _)| rows.first[i + 1] - 1)
        .collect();
    let hf = layer_norm(&x.select(ndarray::Axis(0), &wanted), &w.ln_f);
    let mut logits = Array2::zeros((wanted.len(), d.vocab + 1));
    // rows at one position in the transition share a head matrix: one product per position
    for k in 0..d.transition {
        let at: Vec<usize> = (0..wanted.len())
            .filter(|&i| rows.pos[wanted[i]] % d.transition == k)
            .collect();
        if at.is_empty() {
            continue;
        }
        let part = hf.select(ndarray::Axis(0), &at).dot(&w.head_t[k]);
        for (r, &i) in at.iter().enumerate() {
            logits.row_mut(i).assign(&part.row(r));
        }
    }
    PartOut {
        qkv: kept,
        logits,
        counts,
    }
}

/// Splits `items` into at most `parts` contiguous runs of about equal rows.
fn split(tree: &Tree, items: &[Item], parts: usize) -> Vec<Range<usize>> {
    let len = |it: &Item| tree.segs[it.seg].tokens.len() - it.start;
    let total: usize = items.iter().map(len).sum();
    let parts = parts.min(total / MIN_ROWS_PER_PART).max(1);
    let mut out = Vec::with_capacity(parts);
    let (mut start, mut acc) = (0, 0);
    for (i, it) in items.iter().enumerate() {
        acc += len(it);
        if acc * parts >= total * (out.len() + 1) && out.len() + 1 < parts {
            out.push(start..i + 1);
            start = i + 1;
        }
    }
    out.push(start..items.len());
    out
}

/// Runs `items` through the model, writing every new token's keys and values into its
/// segment. Returns the logits after the last token of each item that asked for them, in item
/// order, `[wanted, V + 1]`. Every ancestor of an item's segment must be computed already, and
/// no two items may share a segment.
pub(crate) fn forward(
    pool: Option<&rayon::ThreadPool>,
    w: &Weights,
    d: Dims,
    tree: &mut Tree,
    items: &[Item],
    counts: &mut Counts,
) -> Array2<f32> {
    let parts = split(tree, items, pool.map_or(1, |p| p.current_num_threads()));
    let readers = readers(tree, items);
    let outs: Vec<PartOut> = match pool {
        Some(pool) if parts.len() > 1 => {
            let shared: &Tree = tree;
            pool.install(|| {
                parts
                    .par_iter()
                    .map(|r| run_part(w, d, shared, &items[r.clone()], &readers))
                    .collect()
            })
        }
        _ => parts
            .iter()
            .map(|r| run_part(w, d, tree, &items[r.clone()], &readers))
            .collect(),
    };
    let mut logits = Vec::with_capacity(outs.len());
    for (r, out) in parts.iter().zip(&outs) {
        counts.add(out.counts);
        let mut row = 0;
        for it in &items[r.clone()] {
            let seg = &mut tree.segs[it.seg];
            let n = seg.tokens.len() - it.start;
            for (l, qkv) in out.qkv.iter().enumerate() {
                for r in qkv.outer_iter().skip(row).take(n) {
                    let r = r.to_slice().expect("standard layout");
                    seg.keys[l].extend_from_slice(&r[d.embd..2 * d.embd]);
                    seg.values[l].extend_from_slice(&r[2 * d.embd..]);
                }
            }
            row += n;
        }
        logits.push(out.logits.view());
    }
    ndarray::concatenate(ndarray::Axis(0), &logits).expect("equal widths")
}

#[cfg(test)]
mod tests {
    #[test]
    fn erf_matches_libm() {
        // Reference: libm's erff (a port of FreeBSD's msun), on a fine grid over [-6, 6].
        let mut worst = 0.0f32;
        for i in -60_000..=60_000 {
            let x = i as f32 * 1e-4;
            worst = worst.max((super::erf(x) - libm::erff(x)).abs());
        }
        assert!(worst < 5e-7, "max |erf - erff| = {worst}");
    }
}
