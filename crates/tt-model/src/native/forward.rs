//! The Trajectory Transformer's forward pass over new tokens of the segment tree, with the
//! attention read per segment: the keys and values of a segment that several queries share
//! are read once for all of them (tree or cascade attention), rather than once per beam.
//!
//! The arithmetic is TT's (`models/tt/model.py`): pre-LayerNorm blocks, causal attention in
//! which no position attends to a value token, exact (erf) GELU, final LayerNorm and the
//! per-position head. Only the order of float sums differs from the exported graphs.

use super::tree::Tree;
use super::weights::{Linear, Norm, Weights};
use crate::Token;
use ndarray::{s, Array2, ArrayView2};
use std::collections::BTreeMap;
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
    /// Cached positions read from memory: once per segment and pass for all the rows below it.
    pub positions_read: u64,
}

const LN_EPS: f32 = 1e-5;

fn layer_norm(x: &Array2<f32>, n: &Norm) -> Array2<f32> {
    let mut out = x.clone();
    let e = x.ncols() as f32;
    for mut row in out.outer_iter_mut() {
        let mean = row.sum() / e;
        let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / e;
        let inv = 1.0 / (var + LN_EPS).sqrt();
        for ((v, w), b) in row.iter_mut().zip(&n.weight).zip(&n.bias) {
            *v = (*v - mean) * inv * w + b;
        }
    }
    out
}

fn linear(x: ArrayView2<f32>, l: &Linear) -> Array2<f32> {
    let mut y = x.dot(&l.weight.t());
    for mut row in y.outer_iter_mut() {
        for (v, b) in row.iter_mut().zip(&l.bias) {
            *v += b;
        }
    }
    y
}

fn gelu(x: &mut Array2<f32>) {
    x.mapv_inplace(|v| 0.5 * v * (1.0 + libm::erff(v * std::f32::consts::FRAC_1_SQRT_2)));
}

/// `sum a[i] b[i]` in eight lanes, so that the compiler vectorises it.
fn dot(a: &[f32], b: &[f32]) -> f32 {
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

/// The rows of a pass: for every new token its item, window position and embedding input.
struct Rows {
    item: Vec<usize>,
    pos: Vec<usize>,
    first: Vec<usize>,
}

fn rows_of(tree: &Tree, items: &[Item]) -> Rows {
    let mut r = Rows {
        item: Vec::new(),
        pos: Vec::new(),
        first: Vec::with_capacity(items.len() + 1),
    };
    for (i, it) in items.iter().enumerate() {
        r.first.push(r.item.len());
        let seg = &tree.segs[it.seg];
        for j in it.start..seg.tokens.len() {
            r.item.push(i);
            r.pos.push(seg.pos0 + j);
        }
    }
    r.first.push(r.item.len());
    r
}

fn embed(w: &Weights, d: Dims, tree: &Tree, items: &[Item], rows: &Rows) -> Array2<f32> {
    let mut x = Array2::zeros((rows.pos.len(), d.embd));
    for (n, mut out) in x.outer_iter_mut().enumerate() {
        let it = items[rows.item[n]];
        let seg = &tree.segs[it.seg];
        let p = rows.pos[n];
        let tok: Token = seg.tokens[p - seg.pos0];
        let idx = if tok as usize == d.vocab {
            d.vocab * d.transition
        } else {
            tok as usize + (p % d.transition) * d.vocab
        };
        out.assign(&(&w.tok_emb.row(idx) + &w.pos_emb.row(p)));
    }
    x
}

/// The segments a pass's rows read, in the order their sums run: every ancestor segment once
/// with the rows of all items below it (root first), then each item's own segment with its
/// rows. A segment's keys and values are read once per entry, whatever its number of rows.
type Plan = Vec<(usize, Vec<Range<usize>>)>;

fn plan(tree: &Tree, items: &[Item], rows: &Rows) -> Plan {
    let mut groups: BTreeMap<(usize, usize), Vec<Range<usize>>> = BTreeMap::new();
    for (i, it) in items.iter().enumerate() {
        for a in tree.ancestors(it.seg) {
            groups
                .entry((tree.segs[a].pos0, a))
                .or_default()
                .push(rows.first[i]..rows.first[i + 1]);
        }
    }
    let mut plan: Plan = groups.into_iter().map(|((_, a), r)| (a, r)).collect();
    for (i, it) in items.iter().enumerate() {
        let own = rows.first[i]..rows.first[i + 1];
        plan.push((it.seg, std::iter::once(own).collect()));
    }
    plan
}

/// The attention of one layer: scores of every row against every position of its chain, a
/// softmax over the allowed ones (causal, no value token), and the weighted values.
struct Attention<'a> {
    d: Dims,
    tree: &'a Tree,
    layer: usize,
    rows: &'a Rows,
    plan: &'a Plan,
    /// Width of a row's score buffer per head (largest position + 1).
    width: usize,
}

impl Attention<'_> {
    fn allowed(&self, p: usize) -> bool {
        p % self.d.transition != self.d.transition - 1
    }

    /// The positions of segment `seg` that row `n` attends to (before the value mask).
    fn span(&self, seg: usize, n: usize) -> Range<usize> {
        let sg = &self.tree.segs[seg];
        let computed = sg.keys[self.layer].len() / self.d.embd;
        sg.pos0..(self.rows.pos[n] + 1).min(sg.pos0 + computed)
    }

    fn scores(&self, qkv: &Array2<f32>, counts: &mut Counts) -> Vec<f32> {
        let (h_n, e) = (self.d.heads, self.d.embd);
        let hd = e / h_n;
        let scale = 1.0 / (hd as f32).sqrt();
        let mut scores = vec![0.0f32; self.rows.pos.len() * h_n * self.width];
        for (seg, ranges) in self.plan {
            let sg = &self.tree.segs[*seg];
            let keys = &sg.keys[self.layer];
            if self.layer == 0 {
                counts.positions_read += (keys.len() / e) as u64;
            }
            for h in 0..h_n {
                for n in ranges.iter().flat_map(Clone::clone) {
                    let q = &qkv.row(n).to_slice().expect("standard layout")[h * hd..][..hd];
                    let out = &mut scores[(n * h_n + h) * self.width..][..self.width];
                    for p in self.span(*seg, n).filter(|&p| self.allowed(p)) {
                        out[p] = dot(q, &keys[(p - sg.pos0) * e + h * hd..][..hd]) * scale;
                    }
                }
            }
        }
        scores
    }

    /// Scores to probabilities, in place; masked positions become 0 and never reach `exp`.
    fn softmax(&self, scores: &mut [f32], counts: &mut Counts) {
        for (n, &pn) in self.rows.pos.iter().enumerate() {
            counts.attended += (pn + 1) as u64;
            for h in 0..self.d.heads {
                let row = &mut scores[(n * self.d.heads + h) * self.width..][..=pn];
                let max = (0..=pn)
                    .filter(|&p| self.allowed(p))
                    .map(|p| row[p])
                    .fold(f32::NEG_INFINITY, f32::max);
                let mut sum = 0.0f32;
                for (p, v) in row.iter_mut().enumerate() {
                    *v = if self.allowed(p) {
                        (*v - max).exp()
                    } else {
                        0.0
                    };
                    sum += *v;
                }
                let inv = 1.0 / sum;
                row.iter_mut().for_each(|v| *v *= inv);
            }
        }
    }

    fn run(&self, qkv: &Array2<f32>, counts: &mut Counts) -> Array2<f32> {
        let (h_n, e) = (self.d.heads, self.d.embd);
        let hd = e / h_n;
        let mut probs = self.scores(qkv, counts);
        self.softmax(&mut probs, counts);
        let mut y = Array2::<f32>::zeros((self.rows.pos.len(), e));
        for (seg, ranges) in self.plan {
            let sg = &self.tree.segs[*seg];
            let values = &sg.values[self.layer];
            for h in 0..h_n {
                for n in ranges.iter().flat_map(Clone::clone) {
                    let pr = &probs[(n * h_n + h) * self.width..][..self.width];
                    let mut row = y.row_mut(n);
                    let dst = &mut row.as_slice_mut().expect("standard layout")[h * hd..][..hd];
                    for p in self.span(*seg, n).filter(|&p| self.allowed(p)) {
                        let v = &values[(p - sg.pos0) * e + h * hd..][..hd];
                        dst.iter_mut().zip(v).for_each(|(o, x)| *o += pr[p] * x);
                    }
                }
            }
        }
        y
    }
}

/// Runs `items` through the model, writing every new token's keys and values into its
/// segment. Returns the logits after the last token of each item that asked for them, in item
/// order, `[wanted, V + 1]`. Every ancestor of an item's segment must be computed already.
pub(crate) fn forward(
    w: &Weights,
    d: Dims,
    tree: &mut Tree,
    items: &[Item],
    counts: &mut Counts,
) -> Array2<f32> {
    let rows = rows_of(tree, items);
    let n_rows = rows.pos.len();
    counts.rows += n_rows as u64;
    let e = d.embd;
    let width = rows.pos.iter().max().map_or(0, |p| p + 1);
    let mut x = embed(w, d, tree, items, &rows);
    let plan = plan(tree, items, &rows);
    for (layer, b) in w.blocks.iter().enumerate() {
        let qkv = linear(layer_norm(&x, &b.ln1).view(), &b.qkv);
        for (i, it) in items.iter().enumerate() {
            let seg = &mut tree.segs[it.seg];
            for n in rows.first[i]..rows.first[i + 1] {
                let r = qkv.row(n);
                let r = r.as_slice().expect("standard layout");
                seg.keys[layer].extend_from_slice(&r[e..2 * e]);
                seg.values[layer].extend_from_slice(&r[2 * e..3 * e]);
            }
        }
        let att = Attention {
            d,
            tree,
            layer,
            rows: &rows,
            plan: &plan,
            width,
        };
        let y = att.run(&qkv, counts);
        x += &linear(y.view(), &b.proj);
        let mut m = linear(layer_norm(&x, &b.ln2).view(), &b.fc);
        gelu(&mut m);
        x += &linear(m.view(), &b.out);
    }
    let wanted: Vec<usize> = items
        .iter()
        .enumerate()
        .filter(|(_, it)| it.logits)
        .map(|(i, _)| rows.first[i + 1] - 1)
        .collect();
    let last = x.select(ndarray::Axis(0), &wanted);
    let hf = layer_norm(&last, &w.ln_f);
    let mut logits = Array2::zeros((wanted.len(), d.vocab + 1));
    // rows at one position in the transition share a head matrix: one product per position
    for k in 0..d.transition {
        let at: Vec<usize> = (0..wanted.len())
            .filter(|&i| rows.pos[wanted[i]] % d.transition == k)
            .collect();
        if at.is_empty() {
            continue;
        }
        let part = hf.select(ndarray::Axis(0), &at).dot(&w.head[k].t());
        for (r, &i) in at.iter().enumerate() {
            logits.slice_mut(s![i, ..]).assign(&part.row(r));
        }
    }
    logits
}
