//! The simple matching coefficient: the incremental tracker against the from-scratch matrix of
//! the replayed sequences, and positive semidefiniteness against two independent arguments.

#![allow(clippy::needless_range_loop)] // index loops mirror the formulas

mod common;

use portfolio::instances::BeamTree;
use portfolio::{smc_matrix, PortfolioProblem, SimilarityError, SimilarityTracker};
use proptest::prelude::*;

fn refs(seqs: &[Vec<u32>]) -> Vec<&[u32]> {
    seqs.iter().map(|s| s.as_slice()).collect()
}

/// Plain textbook Cholesky; `None` when a pivot is not positive.
fn cholesky_ok(a: &ndarray::Array2<f64>) -> bool {
    let n = a.nrows();
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[[i, j]];
            for c in 0..j {
                s -= l[i * n + c] * l[j * n + c];
            }
            if i == j {
                if s <= 0.0 {
                    return false;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    true
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Extending step by step (with re-selections in between, as pruning does, one or two
    /// before each extension) gives exactly the from-scratch matrix of the full sequences, for
    /// byte-sized and wider tokens.
    #[test]
    fn incremental_equals_from_scratch(t in common::tree(48), seed in any::<u64>(), reselect in any::<u64>(), wide in any::<bool>()) {
        let mut steps = t.steps(seed);
        if wide {
            // Tokens beyond a byte take the tracker's general (u32) path.
            steps.iter_mut().flat_map(|s| s.tokens.iter_mut().flatten()).for_each(|t| *t = *t * 1009 + 7);
        }
        let mut tracker = SimilarityTracker::new(1);
        let mut seqs: Vec<Vec<u32>> = vec![Vec::new()];
        for step in &steps {
            tracker.extend(&step.parents, &step.token_slices()).unwrap();
            seqs = step.parents.iter().zip(&step.tokens).map(|(&p, tk)| seqs[p].iter().chain(tk).copied().collect()).collect();
            let scratch = smc_matrix(&refs(&seqs)).unwrap();
            prop_assert_eq!(&tracker.matrix(), &scratch);
            let mut reused = ndarray::Array2::zeros((3, 3));
            tracker.matrix_into(&mut reused);
            prop_assert_eq!(&reused, &scratch);
            // A re-selection with repeats (PBS samples with replacement).
            let n = seqs.len();
            let pick: Vec<usize> = (0..n).map(|i| ((reselect >> (i % 61)) as usize + i * 7) % n).collect();
            tracker.reorder(&pick).unwrap();
            seqs = pick.iter().map(|&i| seqs[i].clone()).collect();
            prop_assert_eq!(tracker.matrix(), smc_matrix(&refs(&seqs)).unwrap());
            // A second one before the next extension: the two compose.
            let back: Vec<usize> = (0..n).rev().collect();
            tracker.reorder(&back).unwrap();
            seqs.reverse();
            let scratch = smc_matrix(&refs(&seqs)).unwrap();
            let same = seqs[0].iter().zip(&seqs[n - 1]).filter(|(a, b)| a == b).count();
            prop_assert_eq!(tracker.matches(0, n - 1) as usize, same);
            tracker.matrix_into(&mut reused);
            prop_assert_eq!(&reused, &scratch);
        }
        prop_assert_eq!(tracker.common_length(), steps.len() * 25);
        prop_assert_eq!(BeamTree::sequences(&steps).len(), tracker.len());
    }

    /// The problem built from the tracker without re-checking its matrix is the problem that
    /// the fully checked constructor builds from the same matrix, which passes every check
    /// (reference: `PortfolioProblem::new` on the from-scratch SMC matrix).
    #[test]
    fn problem_from_the_tracker_is_the_checked_problem(t in common::tree(48), seed in any::<u64>()) {
        let steps = t.steps(seed);
        let mut tracker = SimilarityTracker::new(1);
        let mut seqs: Vec<Vec<u32>> = vec![Vec::new()];
        for step in &steps {
            tracker.extend(&step.parents, &step.token_slices()).unwrap();
            seqs = step.parents.iter().zip(&step.tokens).map(|(&p, tk)| seqs[p].iter().chain(tk).copied().collect()).collect();
            let n = seqs.len();
            let mu: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
            let u: Vec<f64> = (0..n).map(|i| 0.1 + (i % 5) as f64 * 0.2).collect();
            let checked = PortfolioProblem::new(mu.clone(), u.clone(), smc_matrix(&refs(&seqs)).unwrap(), 1.0, 0.1).unwrap();
            let fast = PortfolioProblem::from_tracker(mu, u, &tracker, ndarray::Array2::zeros((1, 1)), 1.0, 0.1).unwrap();
            prop_assert_eq!(fast, checked);
        }
    }

    /// S is PSD: x'Sx equals (1/L) sum over positions and tokens of (sum of x over the rows
    /// carrying that token)^2, and a Cholesky of S + 1e-9 I succeeds.
    #[test]
    fn smc_is_psd(t in common::tree(48), seed in any::<u64>(), x in prop::collection::vec(-1.0f64..1.0, 48)) {
        let seqs = BeamTree::sequences(&t.steps(seed));
        let s = smc_matrix(&refs(&seqs)).unwrap();
        let n = seqs.len();
        let len = seqs[0].len();
        let mut quad = 0.0;
        for i in 0..n { for j in 0..n { quad += x[i] * s[[i, j]] * x[j]; } }
        let mut sos = 0.0;
        for k in 0..len {
            let mut by_token = std::collections::HashMap::new();
            for i in 0..n { *by_token.entry(seqs[i][k]).or_insert(0.0) += x[i]; }
            sos += by_token.values().map(|v: &f64| v * v).sum::<f64>();
        }
        sos /= len as f64;
        prop_assert!((quad - sos).abs() < 1e-9 * (1.0 + sos));
        let shifted = &s + &(ndarray::Array2::<f64>::eye(n) * 1e-9);
        prop_assert!(cholesky_ok(&shifted));
    }
}

#[test]
fn hand_computed_matrix() {
    // 4-token sequences: a/b agree at 2 positions, a/c at 1, b/c at 0.
    let a = [1, 2, 3, 4];
    let b = [1, 2, 0, 0];
    let c = [9, 9, 3, 9];
    let s = smc_matrix(&[&a, &b, &c]).unwrap();
    assert_eq!(
        s,
        ndarray::array![[1.0, 0.5, 0.25], [0.5, 1.0, 0.0], [0.25, 0.0, 1.0]]
    );
}

#[test]
fn empty_sequences_are_all_ones_by_convention() {
    assert_eq!(
        smc_matrix(&[&[], &[]]).unwrap(),
        ndarray::Array2::<f64>::ones((2, 2))
    );
    assert_eq!(
        SimilarityTracker::new(3).matrix(),
        ndarray::Array2::<f64>::ones((3, 3))
    );
}

#[test]
fn from_sequences_matches_smc() {
    let a = [1, 2, 3];
    let b = [1, 5, 3];
    let t = SimilarityTracker::from_sequences(&[&a, &b, &a]).unwrap();
    assert_eq!(t.matrix(), smc_matrix(&[&a, &b, &a]).unwrap());
    assert_eq!(t.matches(0, 1), 2);
}

#[test]
fn bad_input_is_a_typed_error() {
    assert_eq!(
        smc_matrix(&[&[1, 2], &[1]]),
        Err(SimilarityError::RaggedSequences {
            index: 1,
            len: 1,
            expected: 2
        })
    );
    let mut t = SimilarityTracker::new(2);
    assert_eq!(
        t.extend(&[0, 2], &[&[1], &[2]]),
        Err(SimilarityError::ParentOutOfRange {
            child: 1,
            parent: 2,
            rows: 2
        })
    );
    assert_eq!(
        t.extend(&[0], &[&[1], &[2]]),
        Err(SimilarityError::ChildCountMismatch {
            parents: 1,
            tokens: 2
        })
    );
    assert_eq!(
        t.extend(&[0, 1], &[&[1, 2], &[2]]),
        Err(SimilarityError::RaggedExtension {
            index: 1,
            len: 1,
            expected: 2
        })
    );
    assert_eq!(
        t.reorder(&[5]),
        Err(SimilarityError::ParentOutOfRange {
            child: 0,
            parent: 5,
            rows: 2
        })
    );
    // A rejected update leaves the tracker untouched.
    assert_eq!(t, SimilarityTracker::new(2));
}
