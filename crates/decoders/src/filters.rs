//! Logit filters (temperature, top-k, TT's cdf filter, nucleus) as small composable pieces, and
//! the sampler that applies a chain of them to one row of logits.
//!
//! A decoder never grows a flag per filter: it holds a [`FilterChain`] per token kind (action,
//! observation) and the sampler applies the chain in order, exactly like Hugging Face's logits
//! processors. TT's `sample` applies its cdf filter and then top-k; a TT-equivalent chain is
//! built by [`FilterChain::tt`].

use crate::PlanRng;
use rand::RngExt;
use std::fmt::Debug;
use std::sync::Arc;

/// The fill TT's cdf filter writes into removed logits: `-1000`, not `-inf`, so a row whose
/// every token is removed stays samplable (uniformly), as in TT.
pub const CDF_FILL: f64 = -1000.0;

/// One transformation of a row of logits (in `f64`, `V + 1` entries including stop).
pub trait LogitFilter: Debug + Send + Sync {
    /// Transforms `logits` in place; `scratch` is a reusable buffer so the hot loop does not
    /// allocate.
    fn apply(&self, logits: &mut [f64], scratch: &mut Vec<f64>);

    /// Whether the filter keeps only the maximal logits (greedy), which lets the sampler skip
    /// the softmax when it is the only filter.
    fn is_greedy(&self) -> bool {
        false
    }
}

/// Divides logits by `T` (> 0): `T < 1` sharpens, `T > 1` flattens.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Temperature(f64);

impl Temperature {
    /// `None` unless `t` is finite and positive.
    pub fn new(t: f64) -> Option<Self> {
        (t.is_finite() && t > 0.0).then_some(Self(t))
    }
}

impl LogitFilter for Temperature {
    fn apply(&self, logits: &mut [f64], _: &mut Vec<f64>) {
        for x in logits.iter_mut() {
            *x /= self.0;
        }
    }
}

/// Keeps the `k` largest logits (and any tied with the k-th), sets the rest to `-inf`: TT's
/// `top_k_logits`. `k = 1` is greedy decoding (ties stay samplable, as in TT).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopK(usize);

impl TopK {
    /// `None` for `k = 0`.
    pub fn new(k: usize) -> Option<Self> {
        (k > 0).then_some(Self(k))
    }
}

impl LogitFilter for TopK {
    fn is_greedy(&self) -> bool {
        self.0 == 1
    }

    fn apply(&self, logits: &mut [f64], scratch: &mut Vec<f64>) {
        if self.0 >= logits.len() {
            return;
        }
        let kth = if self.0 == 1 {
            logits.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        } else {
            scratch.clear();
            scratch.extend_from_slice(logits);
            let (_, kth, _) = scratch.select_nth_unstable_by(self.0 - 1, |a, b| b.total_cmp(a));
            *kth
        };
        for x in logits.iter_mut() {
            if *x < kth {
                *x = f64::NEG_INFINITY;
            }
        }
    }
}

/// TT's `filter_cdf`: sort the probabilities ascending, find the largest one whose cumulative
/// sum is still below `threshold` (the smallest one if none is), and set every logit whose
/// probability is `<=` that to [`CDF_FILL`]. It removes roughly the least likely `threshold`
/// of the mass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cdf(f64);

impl Cdf {
    /// `None` unless `0 <= threshold <= 1`.
    pub fn new(threshold: f64) -> Option<Self> {
        (0.0..=1.0).contains(&threshold).then_some(Self(threshold))
    }
}

impl LogitFilter for Cdf {
    fn apply(&self, logits: &mut [f64], scratch: &mut Vec<f64>) {
        softmax_into(logits, scratch);
        let n = logits.len();
        // scratch[..n] = probs; sort a copy in scratch[n..].
        scratch.extend_from_within(..n);
        sort_probabilities(&mut scratch[n..]);
        let mut cum = 0.0;
        let mut below: usize = 0;
        for p in &scratch[n..] {
            cum += p;
            if cum < self.0 {
                below += 1;
            } else {
                break;
            }
        }
        let cut = scratch[n + below.saturating_sub(1)];
        for (x, p) in logits.iter_mut().zip(&scratch[..n]) {
            if *p <= cut {
                *x = CDF_FILL;
            }
        }
    }
}

/// Nucleus (top-p) filtering: keep the most likely tokens until their mass reaches `p` (at
/// least one token), set the rest to `-inf`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TopP(f64);

impl TopP {
    /// `None` unless `0 < p <= 1`.
    pub fn new(p: f64) -> Option<Self> {
        (p > 0.0 && p <= 1.0).then_some(Self(p))
    }
}

impl LogitFilter for TopP {
    fn apply(&self, logits: &mut [f64], scratch: &mut Vec<f64>) {
        softmax_into(logits, scratch);
        let n = logits.len();
        scratch.extend_from_within(..n);
        sort_probabilities(&mut scratch[n..]);
        scratch[n..].reverse();
        let mut cum = 0.0;
        let mut cut = scratch[n];
        for p in &scratch[n..] {
            cut = *p;
            cum += p;
            if cum >= self.0 {
                break;
            }
        }
        for (x, p) in logits.iter_mut().zip(&scratch[..n]) {
            if *p < cut {
                *x = f64::NEG_INFINITY;
            }
        }
    }
}

/// Sorts probabilities ascending. They are never negative, and the bit patterns of
/// non-negative floats order as their values, so sorting the bits as integers gives the order
/// `f64::total_cmp` gives, with integer comparisons.
fn sort_probabilities(p: &mut [f64]) {
    p.sort_unstable_by_key(|x| x.to_bits());
}

/// Writes `softmax(logits)` into `out[..n]` (clearing it first).
pub(crate) fn softmax_into(logits: &[f64], out: &mut Vec<f64>) {
    out.clear();
    let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    out.extend(logits.iter().map(|x| x - max));
    crate::exp::exp_in_place(out);
    let sum: f64 = out.iter().sum();
    for p in out.iter_mut() {
        *p /= sum;
    }
}

/// An ordered list of filters applied before sampling one token.
#[derive(Debug, Clone, Default)]
pub struct FilterChain {
    filters: Vec<Arc<dyn LogitFilter>>,
}

impl FilterChain {
    /// No filtering: ancestral sampling from the raw softmax.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends `filter` (applied after the ones already in the chain).
    pub fn then(mut self, filter: impl LogitFilter + 'static) -> Self {
        self.filters.push(Arc::new(filter));
        self
    }

    /// Greedy decoding (TT's `k = 1`).
    pub fn greedy() -> Self {
        Self::new().then(TopK(1))
    }

    /// TT's `sample(topk=k, cdf=cdf)`: the cdf filter first, then top-k.
    pub fn tt(k: Option<TopK>, cdf: Option<Cdf>) -> Self {
        let mut chain = Self::new();
        if let Some(c) = cdf {
            chain = chain.then(c);
        }
        if let Some(k) = k {
            chain = chain.then(k);
        }
        chain
    }

    /// Number of filters.
    pub fn len(&self) -> usize {
        self.filters.len()
    }

    /// Whether the chain is empty (plain ancestral sampling).
    pub fn is_empty(&self) -> bool {
        self.filters.is_empty()
    }
}

/// Samples tokens from rows of logits through a [`FilterChain`], reusing its buffers.
#[derive(Debug, Default)]
pub struct TokenSampler {
    row: Vec<f64>,
    scratch: Vec<f64>,
}

impl TokenSampler {
    /// A sampler with empty buffers (they grow to `V + 1` on first use).
    pub fn new() -> Self {
        Self::default()
    }

    /// Filters `logits` with `chain` and samples one index from the softmax of the result,
    /// never `exclude` (the search loop excludes the stop token: it is not a bin). Returns
    /// `None` if no token has positive probability. A row with a single survivor (greedy
    /// without ties) consumes no randomness.
    pub fn sample(
        &mut self,
        logits: &[f32],
        chain: &FilterChain,
        exclude: Option<usize>,
        rng: &mut PlanRng,
    ) -> Option<usize> {
        if let [only] = chain.filters.as_slice() {
            if only.is_greedy() {
                return greedy(logits, exclude, rng);
            }
        }
        self.row.clear();
        self.row.extend(logits.iter().map(|x| f64::from(*x)));
        for f in &chain.filters {
            f.apply(&mut self.row, &mut self.scratch);
        }
        if let Some(x) = exclude.and_then(|i| self.row.get_mut(i)) {
            *x = f64::NEG_INFINITY;
        }
        let max = self.row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if max == f64::NEG_INFINITY || max.is_nan() {
            return None;
        }
        let mut sum = 0.0;
        let mut survivors = 0;
        let mut last = 0;
        self.row.iter_mut().for_each(|x| *x -= max);
        crate::exp::exp_in_place(&mut self.row);
        for (i, x) in self.row.iter().enumerate() {
            if *x > 0.0 {
                survivors += 1;
                last = i;
            }
            sum += *x;
        }
        if survivors == 1 {
            return Some(last);
        }
        let mut u = rng.random::<f64>() * sum;
        for (i, w) in self.row.iter().enumerate() {
            if u < *w {
                return Some(i);
            }
            u -= w;
        }
        Some(last)
    }
}

/// Greedy decoding straight from the raw logits: the maximum, uniformly among exact ties (what
/// sampling after `TopK(1)` does), without a softmax.
fn greedy(logits: &[f32], exclude: Option<usize>, rng: &mut PlanRng) -> Option<usize> {
    let candidates = || {
        logits
            .iter()
            .enumerate()
            .filter(move |(i, _)| Some(*i) != exclude)
    };
    let max = candidates()
        .map(|(_, x)| *x)
        .fold(f32::NEG_INFINITY, f32::max);
    if max == f32::NEG_INFINITY || max.is_nan() {
        return None;
    }
    let ties = candidates().filter(|(_, x)| **x == max).count();
    let pick = if ties == 1 {
        0
    } else {
        rng.random_range(0..ties)
    };
    candidates()
        .filter(|(_, x)| **x == max)
        .nth(pick)
        .map(|(i, _)| i)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn apply(f: impl LogitFilter, logits: &[f64]) -> Vec<f64> {
        let mut l = logits.to_vec();
        f.apply(&mut l, &mut Vec::new());
        l
    }

    #[test]
    fn probabilities_sort_as_total_cmp_sorts_them() {
        // Against the standard library's `total_cmp` order, on rows with zeros, subnormals,
        // ties and ones.
        let mut rng = PlanRng::seed_from_u64(3);
        for _ in 0..200 {
            let mut row: Vec<f64> = (0..101)
                .map(|_| match rng.random_range(0..6) {
                    0 => 0.0,
                    1 => f64::from_bits(rng.random_range(1..1000)),
                    2 => 0.25,
                    3 => 1.0,
                    _ => rng.random::<f64>().powi(8),
                })
                .collect();
            let mut want = row.clone();
            want.sort_unstable_by(f64::total_cmp);
            sort_probabilities(&mut row);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&row), bits(&want));
        }
    }

    #[test]
    fn sampling_with_the_skip_draws_what_every_exp_draws() {
        // Against the sampler's arithmetic with `exp` called on every entry: the same filters,
        // the same generator, the same tokens, through TT's cdf-then-top-k chain.
        let chain = FilterChain::tt(TopK::new(20), Cdf::new(0.6));
        let mut sampler = TokenSampler::new();
        let (mut rng, mut reference_rng) = (PlanRng::seed_from_u64(9), PlanRng::seed_from_u64(9));
        let mut logits_rng = PlanRng::seed_from_u64(10);
        for _ in 0..500 {
            let logits: Vec<f32> = (0..101)
                .map(|_| logits_rng.random_range(-12.0f32..6.0))
                .collect();
            let got = sampler.sample(&logits, &chain, Some(100), &mut rng);
            let mut row: Vec<f64> = logits.iter().map(|x| f64::from(*x)).collect();
            let mut scratch = Vec::new();
            for f in &chain.filters {
                f.apply(&mut row, &mut scratch);
            }
            row[100] = f64::NEG_INFINITY;
            let max = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let w: Vec<f64> = row.iter().map(|x| (x - max).exp()).collect();
            let mut u = reference_rng.random::<f64>() * w.iter().sum::<f64>();
            let mut want = w.iter().rposition(|x| *x > 0.0);
            for (i, wi) in w.iter().enumerate() {
                if u < *wi {
                    want = Some(i);
                    break;
                }
                u -= wi;
            }
            assert_eq!(got, want);
        }
    }

    // Against TT's filter_cdf worked by hand: probs (0.1, 0.2, 0.32, 0.38) sorted cumsum
    // 0.1, 0.3, 0.62, 1.0: the largest below 0.6 is 0.2, so 0.1 and 0.2 get -1000.
    #[test]
    fn cdf_matches_tt_by_hand() {
        let l: Vec<f64> = [0.1f64, 0.2, 0.32, 0.38].iter().map(|p| p.ln()).collect();
        let out = apply(Cdf(0.6), &l);
        assert_eq!(out[0], CDF_FILL);
        assert_eq!(out[1], CDF_FILL);
        assert_eq!(out[2], l[2]);
        assert_eq!(out[3], l[3]);
        // No cumulative sum below the threshold: TT's argmax of an all-zero mask is 0, so the
        // smallest probability is still removed.
        let out = apply(Cdf(0.05), &l);
        assert_eq!(out[0], CDF_FILL);
        assert_eq!(&out[1..], &l[1..]);
    }

    #[test]
    fn top_k_keeps_ties_and_top_p_keeps_the_nucleus() {
        let l = [1.0, 3.0, 3.0, 2.0];
        let out = apply(TopK(1), &l);
        assert_eq!(out, vec![f64::NEG_INFINITY, 3.0, 3.0, f64::NEG_INFINITY]);
        let out = apply(TopK(3), &l);
        assert_eq!(out, vec![f64::NEG_INFINITY, 3.0, 3.0, 2.0]);
        // probs (0.5, 0.3, 0.2): p = 0.7 keeps 0.5 and 0.3.
        let l: Vec<f64> = [0.5f64, 0.3, 0.2].iter().map(|p| p.ln()).collect();
        let out = apply(TopP(0.7), &l);
        assert!(out[0].is_finite() && out[1].is_finite() && out[2] == f64::NEG_INFINITY);
        assert_eq!(apply(Temperature(2.0), &[2.0, -4.0]), vec![1.0, -2.0]);
    }

    // Against the closed-form distribution: sampling frequencies of (0.1, 0.2, 0.3, 0.4)
    // within 5 binomial standard deviations over 40k draws.
    #[test]
    fn sampler_follows_the_softmax() {
        let probs = [0.1f32, 0.2, 0.3, 0.4];
        let l: Vec<f32> = probs.iter().map(|p| p.ln()).collect();
        let mut s = TokenSampler::new();
        let mut rng = PlanRng::seed_from_u64(7);
        let n = 40_000;
        let mut counts = [0usize; 4];
        for _ in 0..n {
            counts[s.sample(&l, &FilterChain::new(), None, &mut rng).unwrap()] += 1;
        }
        for (c, p) in counts.iter().zip(probs) {
            let p = f64::from(p);
            let sd = (n as f64 * p * (1.0 - p)).sqrt();
            assert!((*c as f64 - n as f64 * p).abs() < 5.0 * sd, "{counts:?}");
        }
        assert_eq!(
            s.sample(&l, &FilterChain::greedy(), None, &mut rng),
            Some(3)
        );
        // Greedy with a tie picks both tied tokens, never the others.
        let tied = [1.0f32, 5.0, 0.0, 5.0];
        let mut hit = [0usize; 4];
        for _ in 0..200 {
            hit[s
                .sample(&tied, &FilterChain::greedy(), None, &mut rng)
                .unwrap()] += 1;
        }
        assert!(
            hit[0] == 0 && hit[2] == 0 && hit[1] > 50 && hit[3] > 50,
            "{hit:?}"
        );
        // The excluded token is never drawn, greedy or not.
        assert_eq!(
            s.sample(&tied, &FilterChain::greedy(), Some(3), &mut rng),
            Some(1)
        );
        for _ in 0..100 {
            assert_ne!(
                s.sample(&l, &FilterChain::new(), Some(3), &mut rng),
                Some(3)
            );
        }
        let dead = [f32::NEG_INFINITY; 3];
        assert_eq!(s.sample(&dead, &FilterChain::new(), None, &mut rng), None);
    }
}
