//! The Trajectory Transformer's forward pass over new tokens of the segment tree, with the
//! attention read per segment: the keys and values of a segment that several queries share
//! are stored once and read by all of them in turn while they are in cache (tree or cascade
//! attention), rather than copied per beam.
//!
//! The arithmetic is TT's (`models/tt/model.py`): pre-LayerNorm blocks, causal attention in
//! which no position attends to a value token, exact (erf) GELU, final LayerNorm and the
//! per-position head. Only the order of float sums differs from the exported graphs.
//!
//! A pass's items are independent (each reads only segments computed before the pass, and its
//! own tokens), so a pass splits its items over the threads, each part running every layer on
//! its own rows. Each row is computed the same way whatever part it is in, so the numbers do
//! not depend on the number of threads.

use super::attend;
use super::gemm;
use super::tree::Tree;
use super::weights::{Linear, Norm, Weights};
use crate::Token;
use ndarray::{Array2, ArrayView2};
use std::ops::Range;

/// The sizes the pass needs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dims {
    pub vocab: usize,
    pub transition: usize,
    pub heads: usize,
    pub embd: usize,
    /// Whether the kernels run as AVX2/FMA instructions (the CPU has them and the options
    /// allow them) or as their plain code: the same bits either way.
    pub fma: bool,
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

/// Rows per part below which a pass is not split.
const MIN_ROWS_PER_PART: usize = 16;

/// TT's LayerNorm of every row of `x`, into a new array (written once, not copied from `x`
/// first).
fn layer_norm(x: &Array2<f32>, n: &Norm) -> Array2<f32> {
    let (rows, e) = x.dim();
    let mut out = Vec::with_capacity(rows * e);
    for row in x.as_slice().expect("standard layout").chunks_exact(e) {
        let mean = lane_sum(row.iter().copied()) / e as f32;
        let var = lane_sum(row.iter().map(|v| (v - mean) * (v - mean))) / e as f32;
        let inv = 1.0 / (var + LN_EPS).sqrt();
        out.extend(
            row.iter()
                .zip(&n.weight)
                .zip(&n.bias)
                .map(|((v, w), b)| (v - mean) * inv * w + b),
        );
    }
    Array2::from_shape_vec((rows, e), out).expect("rows x width")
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
#[inline(always)]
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

/// `x W^T + b` ([`gemm::affine`]: packed weights, one fused chain per output and then the
/// bias), optionally followed by TT's exact GELU.
fn linear(x: ArrayView2<f32>, l: &Linear, gelu: bool, fma: bool) -> Array2<f32> {
    let (rows, out) = (x.nrows(), l.panels.outputs);
    let x = x.as_slice().expect("standard layout");
    let mut y = gemm::affine_new(x, rows, &l.panels, &l.bias, fma);
    if gelu {
        #[cfg(target_arch = "x86_64")]
        if fma {
            // SAFETY: `fma` is only set where the CPU has AVX2 (and FMA).
            unsafe { gelu_avx2(&mut y) };
        } else {
            gelu_in_place(&mut y);
        }
        #[cfg(not(target_arch = "x86_64"))]
        gelu_in_place(&mut y);
    }
    Array2::from_shape_vec((rows, out), y).expect("rows x outputs")
}

/// TT's exact GELU, `0.5 x (1 + erf(x / sqrt 2))`, in place.
#[inline(always)]
fn gelu_in_place(y: &mut [f32]) {
    y.iter_mut()
        .for_each(|v| *v = 0.5 * *v * (1.0 + erf(*v * std::f32::consts::FRAC_1_SQRT_2)));
}

/// [`gelu_in_place`] compiled for AVX2: eight lanes of the same operations (no fused ones),
/// so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn gelu_avx2(y: &mut [f32]) {
    gelu_in_place(y)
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
}

fn plan(tree: &Tree, items: &[Item], rows: &Rows) -> Plan {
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

thread_local! {
    /// A thread's attention probabilities, `[rows, heads, width]` of the largest part so far.
    static SCRATCH: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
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
    /// Whether a row may attend to each window position `0..width` (1) or not (0: a value
    /// token).
    mask: &'a [f32],
}

impl Attention<'_> {
    fn run(&self, counts: &mut Counts) -> Array2<f32> {
        if self.layer == 0 {
            for en in &self.plan.entries {
                if let Source::Tree { .. } = en.src {
                    counts.positions_read += en.span.len() as u64;
                }
            }
            counts.attended += self.rows.pos.iter().map(|&p| (p + 1) as u64).sum::<u64>();
        }
        #[cfg(target_arch = "x86_64")]
        if self.d.fma {
            // SAFETY: `fma` is only set where the CPU has AVX2 and FMA.
            return unsafe { self.compute_fma() };
        }
        self.compute::<false>()
    }

    /// [`Self::compute`] with the AVX2 and FMA kernels (the same bits as the plain ones).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn compute_fma(&self) -> Array2<f32> {
        self.compute::<true>()
    }

    /// The keys (`value` false) or values of an entry as a flat buffer from its first
    /// position, and the stride between positions.
    #[inline(always)]
    fn raw(&self, src: Source, span: &Range<usize>, value: bool) -> (&[f32], usize) {
        let e = self.d.embd;
        match src {
            Source::Tree { seg } => {
                let sg = &self.tree.segs[seg];
                let buf = if value {
                    &sg.values[self.layer]
                } else {
                    &sg.keys[self.layer]
                };
                (&buf[(span.start - sg.pos0) * e..], e)
            }
            Source::New { base } => {
                let all = self.qkv.as_slice().expect("standard layout");
                let off = if value { 2 * e } else { e };
                (&all[base * 3 * e + off..], 3 * e)
            }
        }
    }

    /// Scores of every row against the positions of its chain up to its own (a shared
    /// segment's keys read for all its rows in turn, while they are in cache), a softmax over
    /// the allowed ones (causal, no value token), and the weighted values, all in plan order.
    #[inline(always)]
    fn compute<const FMA: bool>(&self) -> Array2<f32> {
        let n_rows = self.rows.pos.len();
        let stride = self.d.heads * self.width;
        // Every position a row's softmax reads is written by its chain's scores first (the
        // chain covers 0..=pn), so the buffer is reused from pass to pass without clearing.
        // (Taken out and put back rather than used in a closure, which would not be compiled
        // with the caller's AVX2 and FMA.)
        let mut probs = SCRATCH.with_borrow_mut(std::mem::take);
        if probs.len() < n_rows * stride {
            probs.resize(n_rows * stride, 0.0);
        }
        let y = self.compute_with::<FMA>(&mut probs);
        SCRATCH.with_borrow_mut(|s| *s = probs);
        y
    }

    #[inline(always)]
    fn compute_with<const FMA: bool>(&self, probs: &mut [f32]) -> Array2<f32> {
        let (h_n, e) = (self.d.heads, self.d.embd);
        let hd = e / h_n;
        let n_rows = self.rows.pos.len();
        let scale = 1.0 / (hd as f32).sqrt();
        let stride = h_n * self.width;
        let qkv = self.qkv.as_slice().expect("standard layout");
        // how many of an entry's positions row `n` may read (causal within its own item)
        let reach = |n: usize, span: &Range<usize>| {
            (self.rows.pos[n] + 1)
                .saturating_sub(span.start)
                .min(span.len())
        };
        for Entry { src, span, rows } in &self.plan.entries {
            let (keys, ks) = self.raw(*src, span, false);
            for h in 0..h_n {
                for &n in rows {
                    let len = reach(n, span);
                    let q = &qkv[n * 3 * e + h * hd..][..hd];
                    let out = &mut probs[n * stride + h * self.width + span.start..][..len];
                    let keys = &keys[h * hd..];
                    if FMA {
                        // SAFETY: FMA is only set where the CPU has AVX2 and FMA.
                        #[cfg(target_arch = "x86_64")]
                        unsafe {
                            attend::fma::scores(q, keys, ks, scale, out)
                        }
                    } else {
                        attend::scores(q, keys, ks, scale, out);
                    }
                }
            }
        }
        for (n, &pn) in self.rows.pos.iter().enumerate() {
            for h in 0..h_n {
                let row = &mut probs[n * stride + h * self.width..][..=pn];
                if FMA {
                    // SAFETY: as for the scores.
                    #[cfg(target_arch = "x86_64")]
                    unsafe {
                        attend::fma::softmax(row, self.mask)
                    }
                } else {
                    attend::softmax(row, self.mask);
                }
            }
        }
        let mut y = vec![0.0f32; n_rows * e];
        for Entry { src, span, rows } in &self.plan.entries {
            let (values, vs) = self.raw(*src, span, true);
            for h in 0..h_n {
                for &n in rows {
                    let len = reach(n, span);
                    let p = &probs[n * stride + h * self.width + span.start..][..len];
                    let out = &mut y[n * e + h * hd..][..hd];
                    let values = &values[h * hd..];
                    if FMA {
                        // SAFETY: as for the scores.
                        #[cfg(target_arch = "x86_64")]
                        unsafe {
                            attend::fma::accumulate(p, values, vs, out)
                        }
                    } else {
                        attend::accumulate(p, values, vs, out);
                    }
                }
            }
        }
        Array2::from_shape_vec((n_rows, e), y).expect("rows x embedding")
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
fn run_part(w: &Weights, d: Dims, tree: &Tree, items: &[Item]) -> PartOut {
    let rows = rows_of(tree, items);
    let mut counts = Counts {
        rows: rows.pos.len() as u64,
        ..Counts::default()
    };
    let width = rows.pos.iter().max().map_or(0, |p| p + 1);
    let plan = plan(tree, items, &rows);
    let mask: Vec<f32> = (0..width)
        .map(|p| f32::from(u8::from(p % d.transition != d.transition - 1)))
        .collect();
    let mut x = embed(w, d, tree, items, &rows);
    let mut kept = Vec::with_capacity(w.blocks.len());
    for (layer, b) in w.blocks.iter().enumerate() {
        let qkv = linear(layer_norm(&x, &b.ln1).view(), &b.qkv, false, d.fma);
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
        x += &linear(y.view(), &b.proj, false, d.fma);
        let m = linear(layer_norm(&x, &b.ln2).view(), &b.fc, true, d.fma);
        x += &linear(m.view(), &b.out, false, d.fma);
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
        let part = linear(
            hf.select(ndarray::Axis(0), &at).view(),
            &w.head[k],
            false,
            d.fma,
        );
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
    let parts = split(tree, items, pool.map_or(1, |p| p.current_num_threads() + 1));
    let outs: Vec<PartOut> = match pool {
        Some(pool) if parts.len() > 1 => {
            // The calling thread computes the first part and the pool's `threads - 1` workers
            // the others, rather than waiting while the pool computes them all.
            let shared: &Tree = tree;
            let mut outs: Vec<Option<PartOut>> = (0..parts.len()).map(|_| None).collect();
            let (first, rest) = outs.split_first_mut().expect("several parts");
            pool.in_place_scope(|s| {
                for (slot, r) in rest.iter_mut().zip(&parts[1..]) {
                    s.spawn(move |_| *slot = Some(run_part(w, d, shared, &items[r.clone()])));
                }
                *first = Some(run_part(w, d, shared, &items[parts[0].clone()]));
            });
            outs.into_iter()
                .map(|o| o.expect("every part ran"))
                .collect()
        }
        _ => parts
            .iter()
            .map(|r| run_part(w, d, tree, &items[r.clone()]))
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
                // One allocation for a re-fill's tokens, not one per doubling.
                seg.keys[l].reserve(n * d.embd);
                seg.values[l].reserve(n * d.embd);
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
