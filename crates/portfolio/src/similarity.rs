//! Simple matching coefficients between token sequences: `S_ij` is the fraction of positions
//! where candidates `i` and `j` carry the same token.
//!
//! `S` is the mean over positions of one-hot Gram matrices, hence positive semidefinite with
//! unit diagonal: a valid correlation matrix for `Sigma = U S U`.
//!
//! During decoding every candidate is a parent beam followed by one new transition, so the
//! match count of two children is their parents' count plus the matches in the new tokens.
//! [`SimilarityTracker`] keeps the integer counts and updates them in `O(N^2 d)` per step
//! instead of rebuilding in `O(N^2 L)`.

use crate::SimilarityError;
use ndarray::Array2;

/// The simple matching matrix of equal-length sequences, built from scratch in `O(N^2 L)`.
///
/// With `L = 0` every entry is 1 by convention: empty sequences are indistinguishable. This
/// is also the state of a fresh [`SimilarityTracker`].
pub fn smc_matrix(sequences: &[&[u32]]) -> Result<Array2<f64>, SimilarityError> {
    let n = sequences.len();
    let len = common_len(sequences.iter().map(|s| s.len())).map_err(|(index, len, expected)| {
        SimilarityError::RaggedSequences {
            index,
            len,
            expected,
        }
    })?;
    if len == 0 {
        return Ok(Array2::ones((n, n)));
    }
    let scale = 1.0 / len as f64;
    let mut s = Array2::ones((n, n));
    for i in 0..n {
        for j in (i + 1)..n {
            let matches = count_equal(sequences[i], sequences[j]);
            let v = matches as f64 * scale;
            s[[i, j]] = v;
            s[[j, i]] = v;
        }
    }
    Ok(s)
}

fn count_equal(a: &[u32], b: &[u32]) -> u32 {
    a.iter().zip(b).map(|(x, y)| u32::from(x == y)).sum()
}

/// `Ok(common length)` or `Err((index, len, expected))` for the first item that differs.
fn common_len(mut lens: impl Iterator<Item = usize>) -> Result<usize, (usize, usize, usize)> {
    let Some(expected) = lens.next() else {
        return Ok(0);
    };
    match lens.enumerate().find(|(_, l)| *l != expected) {
        Some((i, len)) => Err((i + 1, len, expected)),
        None => Ok(expected),
    }
}

/// Incremental simple matching over a population of equal-length sequences that grow by
/// extension of parents (decoding) and are re-selected (pruning).
///
/// Only the pairwise match counts are stored, never the sequences themselves. A re-selection
/// is only noted, and the next extension gathers through both selections at once; rows that
/// come from one stored row are gathered once and copied.
#[derive(Debug, Clone)]
pub struct SimilarityTracker {
    rows: usize,
    length: usize,
    /// Row-major `stored x stored` match counts.
    counts: Vec<u32>,
    /// Rows of `counts`.
    stored: usize,
    /// Row `i` of the population is stored row `selected[i]`, when a re-selection is pending.
    selected: Option<Vec<usize>>,
    /// Next state, swapped in after an update (avoids reallocating every step).
    next: Vec<u32>,
    /// For each stored row, the first new row gathered from it (`usize::MAX`: none yet).
    first_from: Vec<usize>,
    /// Stored rows of the children being gathered.
    sources: Vec<usize>,
    /// New tokens, position-major (`d x rows`).
    tokens: Vec<u32>,
    /// The same as bytes, when every token fits in one.
    tokens8: Vec<u8>,
    /// New matches of one row, in bytes (`d < 256`).
    matches8: Vec<u8>,
}

/// Equal when they track the same population: the same size, length and match counts (a
/// pending re-selection and the scratch buffers do not count).
impl PartialEq for SimilarityTracker {
    fn eq(&self, other: &Self) -> bool {
        let n = self.rows;
        n == other.rows
            && self.length == other.length
            && (0..n).all(|i| (0..n).all(|j| self.matches(i, j) == other.matches(i, j)))
    }
}

impl Eq for SimilarityTracker {}

wider_where_available! {
    /// Adds to each row `i` of `counts` (`m x m`) its matches with every row over the
    /// position-major byte tokens: `counts[i][j] += #{k : tokens[k][i] == tokens[k][j]}`.
    /// Integer counts are exact at any width: 32 lanes where the CPU has AVX2, else SSE2's 16.
    fn count_byte_matches(tokens: &[u8], matches: &mut [u8], counts: &mut [u32], m: usize) =
        count_byte_matches_portable, "avx2"
}

#[inline(always)]
fn count_byte_matches_portable(tokens: &[u8], matches: &mut [u8], counts: &mut [u32], m: usize) {
    for i in 0..m {
        matches.iter_mut().for_each(|a| *a = 0);
        for pos in tokens.chunks_exact(m) {
            let ti = pos[i];
            for (a, &tj) in matches.iter_mut().zip(pos) {
                *a += u8::from(tj == ti);
            }
        }
        let row = &mut counts[i * m..(i + 1) * m];
        for (c, &a) in row.iter_mut().zip(&*matches) {
            *c += u32::from(a);
        }
    }
}

wider_where_available! {
    /// `out = counts * scale`, entry by entry (one rounding each, so the same bits at any
    /// width; AVX2 where the CPU has it).
    fn scale_counts(out: &mut [f64], counts: &[u32], scale: f64) = scale_counts_portable, "avx2"
}

#[inline(always)]
fn scale_counts_portable(out: &mut [f64], counts: &[u32], scale: f64) {
    for (o, &c) in out.iter_mut().zip(counts) {
        *o = c as f64 * scale;
    }
}

impl SimilarityTracker {
    /// `rows` empty sequences; their similarity is all ones by convention (see [`smc_matrix`]).
    pub fn new(rows: usize) -> Self {
        Self {
            rows,
            length: 0,
            counts: vec![0; rows * rows],
            stored: rows,
            selected: None,
            next: Vec::new(),
            first_from: Vec::new(),
            sources: Vec::new(),
            tokens: Vec::new(),
            tokens8: Vec::new(),
            matches8: Vec::new(),
        }
    }

    /// Tracks existing sequences (e.g. a shared context prefix), from scratch.
    pub fn from_sequences(sequences: &[&[u32]]) -> Result<Self, SimilarityError> {
        let mut t = Self::new(1);
        let parents = vec![0; sequences.len()];
        t.extend(&parents, sequences)?;
        Ok(t)
    }

    /// Replaces the population by children: child `i` is sequence `parents[i]` followed by
    /// `new_tokens[i]`; all blocks have one length `d`. Costs `O(N^2 d)`.
    pub fn extend(
        &mut self,
        parents: &[usize],
        new_tokens: &[&[u32]],
    ) -> Result<(), SimilarityError> {
        if parents.len() != new_tokens.len() {
            return Err(SimilarityError::ChildCountMismatch {
                parents: parents.len(),
                tokens: new_tokens.len(),
            });
        }
        self.check_parents(parents)?;
        let d =
            common_len(new_tokens.iter().map(|t| t.len())).map_err(|(index, len, expected)| {
                SimilarityError::RaggedExtension {
                    index,
                    len,
                    expected,
                }
            })?;
        let m = parents.len();
        self.gather(parents);
        // Position-major tokens, so the innermost loop compares one child's token with all
        // others' at that position: a contiguous, vectorisable stream. Byte tokens (TT's
        // vocabularies are 100 bins) with d < 256 count in bytes, 16 lanes per instruction.
        let bytes = d < 256 && new_tokens.iter().all(|b| b.iter().all(|&t| t < 256));
        if bytes {
            self.tokens8.clear();
            self.tokens8.resize(d * m, 0);
            for (i, block) in new_tokens.iter().enumerate() {
                for (k, &tok) in block.iter().enumerate() {
                    self.tokens8[k * m + i] = tok as u8;
                }
            }
            self.matches8.clear();
            self.matches8.resize(m, 0);
            count_byte_matches(&self.tokens8, &mut self.matches8, &mut self.next, m);
        } else {
            self.tokens.clear();
            self.tokens.resize(d * m, 0);
            for (i, block) in new_tokens.iter().enumerate() {
                for (k, &tok) in block.iter().enumerate() {
                    self.tokens[k * m + i] = tok;
                }
            }
            for i in 0..m {
                let row = &mut self.next[i * m..(i + 1) * m];
                for pos in self.tokens.chunks_exact(m) {
                    let ti = pos[i];
                    for (c, &tj) in row.iter_mut().zip(pos) {
                        *c += u32::from(tj == ti);
                    }
                }
            }
        }
        std::mem::swap(&mut self.counts, &mut self.next);
        self.rows = m;
        self.stored = m;
        self.length += d;
        Ok(())
    }

    /// Re-selects rows without adding tokens: row `i` becomes old row `parents[i]`
    /// (rows may repeat, as PBS samples with replacement). Costs `O(N)`: the counts are
    /// gathered by the next [`Self::extend`], or on reading.
    pub fn reorder(&mut self, parents: &[usize]) -> Result<(), SimilarityError> {
        self.check_parents(parents)?;
        let selected = match &self.selected {
            Some(old) => parents.iter().map(|&p| old[p]).collect(),
            None => parents.to_vec(),
        };
        self.selected = Some(selected);
        self.rows = parents.len();
        Ok(())
    }

    /// The similarity matrix `S = counts / L` (all ones while `L = 0`).
    pub fn matrix(&self) -> Array2<f64> {
        let mut out = Array2::zeros((self.rows, self.rows));
        self.matrix_into(&mut out);
        out
    }

    /// Writes `S` into `out`, reusing its buffer when it already has the right shape (the
    /// matrix is rebuilt at every decoding step; at N = 512 a fresh one costs a 2 MB
    /// allocation).
    pub fn matrix_into(&self, out: &mut Array2<f64>) {
        let n = self.rows;
        if out.dim() != (n, n) {
            *out = Array2::zeros((n, n));
        }
        if self.length == 0 {
            out.fill(1.0);
            return;
        }
        let scale = 1.0 / self.length as f64;
        match (out.as_slice_mut(), &self.selected) {
            (Some(o), None) => scale_counts(o, &self.counts, scale),
            _ => {
                for ((i, j), o) in out.indexed_iter_mut() {
                    *o = self.matches(i, j) as f64 * scale;
                }
            }
        }
    }

    /// Number of matching positions of rows `i` and `j`.
    pub fn matches(&self, i: usize, j: usize) -> u32 {
        match &self.selected {
            Some(sel) => self.counts[sel[i] * self.stored + sel[j]],
            None => self.counts[i * self.stored + j],
        }
    }

    /// Number of sequences `N`.
    pub fn len(&self) -> usize {
        self.rows
    }

    /// Whether no sequences are tracked.
    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// The common length `L` of the tracked sequences.
    pub fn common_length(&self) -> usize {
        self.length
    }

    fn check_parents(&self, parents: &[usize]) -> Result<(), SimilarityError> {
        match parents.iter().enumerate().find(|(_, &p)| p >= self.rows) {
            Some((child, &parent)) => Err(SimilarityError::ParentOutOfRange {
                child,
                parent,
                rows: self.rows,
            }),
            None => Ok(()),
        }
    }

    /// `next[i, j] = counts[s_i, s_j]` for the stored rows `s` of `parents` (through a pending
    /// re-selection). Children of one stored row get one gathered row, copied; every entry of
    /// `next` is written, so it is not cleared first.
    fn gather(&mut self, parents: &[usize]) {
        let (n, m) = (self.stored, parents.len());
        self.sources.clear();
        match self.selected.take() {
            Some(sel) => self.sources.extend(parents.iter().map(|&p| sel[p])),
            None => self.sources.extend_from_slice(parents),
        }
        self.next.resize(m * m, 0);
        self.first_from.clear();
        self.first_from.resize(n, usize::MAX);
        for i in 0..m {
            let si = self.sources[i];
            let first = self.first_from[si];
            if first == usize::MAX {
                self.first_from[si] = i;
                let src = &self.counts[si * n..(si + 1) * n];
                let dst = &mut self.next[i * m..(i + 1) * m];
                for (d, &sj) in dst.iter_mut().zip(&self.sources) {
                    *d = src[sj];
                }
            } else {
                self.next.copy_within(first * m..(first + 1) * m, i * m);
            }
        }
    }
}
