//! TT's quantile discretizer, rebuilt from the exported bin edges.

use crate::metadata::ModelMetadata;
use crate::ModelError;

/// Errors of the discretizer: a dimension or bin that does not exist, or probabilities of the
/// wrong length.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DiscretizerError {
    /// `dim` is not below the number of dimensions.
    #[error("dimension {dim} is out of range (the discretizer has {dims})")]
    DimOutOfRange {
        /// Requested dimension.
        dim: usize,
        /// Number of dimensions `D`.
        dims: usize,
    },
    /// `bin` is not below `V`.
    #[error("bin {bin} is out of range 0..{vocab}")]
    BinOutOfRange {
        /// Requested bin.
        bin: usize,
        /// Number of bins `V`.
        vocab: usize,
    },
    /// A probability row whose length is neither `V` nor `V + 1`.
    #[error("probability row has {len} entries, expected {vocab} or {vocab}+1 (with stop)")]
    ProbsLength {
        /// Row length given.
        len: usize,
        /// Number of bins `V`.
        vocab: usize,
    },
}

/// Per-dimension quantile bins: `V + 1` non-decreasing edges per dimension, in the order
/// `[obs, act, r, R]`. Duplicate edges (empty bins) are allowed and never produce NaN.
#[derive(Debug, Clone, PartialEq)]
pub struct Discretizer {
    edges: Vec<Vec<f64>>,
    midpoints: Vec<Vec<f64>>,
    vocab: usize,
}

impl Discretizer {
    /// Builds a discretizer from `edges` (one list per dimension, each `V + 1` non-decreasing
    /// finite values); errors name the offending dimension.
    pub fn new(edges: Vec<Vec<f64>>) -> Result<Self, ModelError> {
        let bad = |reason: String| ModelError::Load {
            path: "<bin edges>".into(),
            reason,
        };
        let first = edges.first().ok_or_else(|| bad("no dimensions".into()))?;
        if first.len() < 3 {
            return Err(bad(format!(
                "dimension 0 has {} edges, need >= 3",
                first.len()
            )));
        }
        let vocab = first.len() - 1;
        for (dim, e) in edges.iter().enumerate() {
            if e.len() != vocab + 1 {
                return Err(bad(format!(
                    "dimension {dim} has {} edges, dimension 0 has {}",
                    e.len(),
                    vocab + 1
                )));
            }
            if let Some(i) = e.iter().position(|x| !x.is_finite()) {
                return Err(bad(format!("dimension {dim}: edge {i} is not finite")));
            }
            if let Some(i) = e.windows(2).position(|w| w[1] < w[0]) {
                return Err(bad(format!(
                    "dimension {dim}: edges {i} and {} decrease",
                    i + 1
                )));
            }
        }
        let midpoints = edges
            .iter()
            .map(|e| e.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect())
            .collect();
        Ok(Self {
            edges,
            midpoints,
            vocab,
        })
    }

    /// The discretizer of an exported model (its edges were validated at load).
    pub fn from_metadata(meta: &ModelMetadata) -> Result<Self, ModelError> {
        Self::new(meta.bin_edges.clone())
    }

    /// Number of bins `V`.
    pub fn vocab_size(&self) -> usize {
        self.vocab
    }

    /// Number of dimensions `D`.
    pub fn dims(&self) -> usize {
        self.edges.len()
    }

    /// The `V + 1` edges of `dim`.
    pub fn edges(&self, dim: usize) -> Result<&[f64], DiscretizerError> {
        self.check_dim(dim)?;
        Ok(&self.edges[dim])
    }

    /// TT's rule: the largest `i` with `x >= edge_i`, clipped to `[0, V-1]` (values below the
    /// first edge, and NaN, give 0; values at or above the last edge give `V - 1`).
    pub fn discretize(&self, dim: usize, x: f64) -> Result<usize, DiscretizerError> {
        self.check_dim(dim)?;
        let count = self.edges[dim].partition_point(|e| *e <= x);
        Ok(count.saturating_sub(1).min(self.vocab - 1))
    }

    /// The midpoint of edges `bin` and `bin + 1`.
    pub fn reconstruct(&self, dim: usize, bin: usize) -> Result<f64, DiscretizerError> {
        self.check_dim(dim)?;
        self.midpoints[dim]
            .get(bin)
            .copied()
            .ok_or(DiscretizerError::BinOutOfRange {
                bin,
                vocab: self.vocab,
            })
    }

    /// `sum_i p_i * reconstruct(dim, i)` over the bins; a trailing stop column is dropped
    /// without renormalising (TT's rule).
    pub fn expectation(&self, dim: usize, probs: &[f32]) -> Result<f64, DiscretizerError> {
        let mids = self.bins_of(dim, probs)?;
        Ok(mids.iter().zip(probs).map(|(m, p)| m * f64::from(*p)).sum())
    }

    /// `sum_i p_i * (reconstruct(dim, i) - E)^2` with `E` the [`expectation`](Self::expectation),
    /// stop column dropped without renormalising, like the expectation.
    pub fn variance(&self, dim: usize, probs: &[f32]) -> Result<f64, DiscretizerError> {
        let mean = self.expectation(dim, probs)?;
        let mids = self.bins_of(dim, probs)?;
        Ok(mids
            .iter()
            .zip(probs)
            .map(|(m, p)| f64::from(*p) * (m - mean) * (m - mean))
            .sum())
    }

    fn bins_of(&self, dim: usize, probs: &[f32]) -> Result<&[f64], DiscretizerError> {
        self.check_dim(dim)?;
        if probs.len() != self.vocab && probs.len() != self.vocab + 1 {
            return Err(DiscretizerError::ProbsLength {
                len: probs.len(),
                vocab: self.vocab,
            });
        }
        Ok(&self.midpoints[dim])
    }

    fn check_dim(&self, dim: usize) -> Result<(), DiscretizerError> {
        if dim < self.edges.len() {
            Ok(())
        } else {
            Err(DiscretizerError::DimOutOfRange {
                dim,
                dims: self.edges.len(),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc() -> Discretizer {
        // Two dimensions, V = 4; the second has a duplicate edge (an empty bin).
        Discretizer::new(vec![
            vec![0.0, 1.0, 2.0, 3.0, 4.0],
            vec![0.0, 1.0, 1.0, 2.0, 5.0],
        ])
        .unwrap()
    }

    #[test]
    fn discretize_follows_tt_rule() {
        // Compared against TT's rule written out by hand: largest i with x >= edge_i, clipped.
        let d = disc();
        assert_eq!(d.discretize(0, -5.0).unwrap(), 0);
        assert_eq!(d.discretize(0, 0.0).unwrap(), 0);
        assert_eq!(d.discretize(0, 0.99).unwrap(), 0);
        assert_eq!(d.discretize(0, 1.0).unwrap(), 1);
        assert_eq!(d.discretize(0, 3.5).unwrap(), 3);
        assert_eq!(d.discretize(0, 4.0).unwrap(), 3);
        assert_eq!(d.discretize(0, 1e9).unwrap(), 3);
        assert_eq!(d.discretize(0, f64::NAN).unwrap(), 0);
        // Duplicate edges: x = 1.0 satisfies x >= edge_1 and x >= edge_2; the largest is 2.
        assert_eq!(d.discretize(1, 1.0).unwrap(), 2);
        assert_eq!(d.discretize(1, 0.5).unwrap(), 0);
    }

    #[test]
    fn reconstruct_is_midpoint() {
        let d = disc();
        assert_eq!(d.reconstruct(0, 2).unwrap(), 2.5);
        assert_eq!(d.reconstruct(1, 1).unwrap(), 1.0);
        assert_eq!(d.reconstruct(1, 3).unwrap(), 3.5);
        assert!(matches!(
            d.reconstruct(0, 4),
            Err(DiscretizerError::BinOutOfRange { .. })
        ));
        assert!(matches!(
            d.discretize(2, 0.0),
            Err(DiscretizerError::DimOutOfRange { .. })
        ));
    }

    #[test]
    fn moments_drop_stop_without_renormalising() {
        // Hand-computed: midpoints 0.5, 1.5, 2.5, 3.5; p = [0.1, 0.2, 0.3, 0.2] + stop 0.2.
        let d = disc();
        let p = [0.1f32, 0.2, 0.3, 0.2, 0.2];
        let e = 0.1 * 0.5 + 0.2 * 1.5 + 0.3 * 2.5 + 0.2 * 3.5;
        assert!((d.expectation(0, &p).unwrap() - e).abs() < 1e-6);
        let v: f64 = [(0.1, 0.5), (0.2, 1.5), (0.3, 2.5), (0.2, 3.5)]
            .iter()
            .map(|(p, m)| p * (m - e) * (m - e))
            .sum();
        assert!((d.variance(0, &p).unwrap() - v).abs() < 1e-6);
        assert!(matches!(
            d.expectation(0, &p[..3]),
            Err(DiscretizerError::ProbsLength { .. })
        ));
    }

    #[test]
    fn rejects_bad_edges() {
        assert!(Discretizer::new(vec![vec![0.0, 2.0, 1.0]]).is_err());
        assert!(Discretizer::new(vec![vec![0.0, 1.0, 2.0], vec![0.0, 1.0]]).is_err());
        assert!(Discretizer::new(vec![vec![0.0, f64::NAN, 2.0]]).is_err());
        assert!(Discretizer::new(vec![]).is_err());
    }
}
