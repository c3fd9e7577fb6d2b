//! PBS's prune draws beams with replacement in proportion to the portfolio weights. Checked
//! with Pearson's chi-square test against the weights themselves, at a fixed seed, with the
//! stated tolerance: reject if the statistic exceeds the 99.9% quantile of chi-square with
//! (non-zero categories - 1) degrees of freedom. Zero-weight candidates must never be drawn.

use decoders::pbs::sample_with_replacement;
use decoders::PlanRng;
use rand::SeedableRng;
use statrs::distribution::{ChiSquared, ContinuousCDF};

/// Draws `draws` beams from `weights` with PBS's prune; returns how often each index was drawn.
fn prune_counts(weights: &[f64], draws: usize, seed: u64) -> Vec<usize> {
    let mut rng = PlanRng::seed_from_u64(seed);
    let kept = sample_with_replacement(weights, draws, &mut rng);
    assert_eq!(kept.len(), draws);
    assert!(kept.windows(2).all(|w| w[0] <= w[1]), "sorted");
    let mut counts = vec![0usize; weights.len()];
    for k in kept {
        counts[k] += 1;
    }
    counts
}

/// Pearson's chi-square test of `counts` against the proportions `weights` (normalised here):
/// `Err` naming the statistic and the critical value when the statistic reaches the 99.9%
/// quantile, or when a zero-weight category was drawn.
fn chi_square_ok(weights: &[f64], counts: &[usize]) -> Result<(), String> {
    assert_eq!(weights.len(), counts.len());
    let draws: usize = counts.iter().sum();
    let total: f64 = weights.iter().sum();
    let mut stat = 0.0;
    let mut categories = 0;
    for (i, (c, w)) in counts.iter().zip(weights).enumerate() {
        if *w == 0.0 {
            if *c != 0 {
                return Err(format!("zero-weight candidate {i} drawn {c} times"));
            }
            continue;
        }
        let expected = draws as f64 * w / total;
        stat += (*c as f64 - expected).powi(2) / expected;
        categories += 1;
    }
    let critical = ChiSquared::new((categories - 1) as f64)
        .unwrap()
        .inverse_cdf(0.999);
    if stat < critical {
        Ok(())
    } else {
        Err(format!(
            "chi-square {stat} >= {critical} (weights {weights:?}, counts {counts:?})"
        ))
    }
}

#[test]
fn prune_samples_in_proportion_to_the_weights() {
    let w = [0.5, 0.25, 0.125, 0.0625, 0.0625, 0.0];
    chi_square_ok(&w, &prune_counts(&w, 20_000, 1)).unwrap();
    // A PBS-like portfolio: a few heavy candidates, many light ones, some exact zeros.
    let mut w: Vec<f64> = (0..64)
        .map(|i| {
            if i % 5 == 0 {
                0.0
            } else {
                1.0 / (1.0 + i as f64)
            }
        })
        .collect();
    w[3] = 4.0;
    let s: f64 = w.iter().sum();
    w.iter_mut().for_each(|x| *x /= s);
    chi_square_ok(&w, &prune_counts(&w, 50_000, 2)).unwrap();
}

/// The check has power and is not over-eager: counts the prune drew from uniform weights are
/// rejected against the proportions `(0.4, 0.2, 0.2, 0.2)` (expected statistic
/// `3000^2 / 8000 + 3 * 1000^2 / 4000 = 1875`, far above the critical value 16.3 at 3 degrees
/// of freedom) and accepted against the uniform ones they came from, and the other way round
/// (expected statistic 2400); a zero-weight category that was drawn is rejected whatever the
/// statistic.
#[test]
fn the_chi_square_check_rejects_wrong_proportions() {
    let uniform = [0.25; 4];
    let counts = prune_counts(&uniform, 20_000, 3);
    let err = chi_square_ok(&[0.4, 0.2, 0.2, 0.2], &counts).unwrap_err();
    assert!(err.starts_with("chi-square"), "{err}");
    chi_square_ok(&uniform, &counts).unwrap();

    let skewed = [0.4, 0.2, 0.2, 0.2];
    let counts = prune_counts(&skewed, 20_000, 4);
    chi_square_ok(&skewed, &counts).unwrap();
    assert!(chi_square_ok(&uniform, &counts).is_err());

    let err = chi_square_ok(&[0.5, 0.5, 0.0], &[10, 10, 1]).unwrap_err();
    assert!(err.contains("zero-weight candidate 2"), "{err}");
}
