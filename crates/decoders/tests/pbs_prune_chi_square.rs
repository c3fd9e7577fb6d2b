//! PBS's prune draws beams with replacement in proportion to the portfolio weights. Checked
//! with Pearson's chi-square test against the weights themselves, at a fixed seed, with the
//! stated tolerance: reject if the statistic exceeds the 99.9% quantile of chi-square with
//! (non-zero categories - 1) degrees of freedom. Zero-weight candidates must never be drawn.

use decoders::pbs::sample_with_replacement;
use decoders::PlanRng;
use rand::SeedableRng;
use statrs::distribution::{ChiSquared, ContinuousCDF};

fn chi_square_ok(weights: &[f64], draws: usize, seed: u64) {
    let mut rng = PlanRng::seed_from_u64(seed);
    let kept = sample_with_replacement(weights, draws, &mut rng);
    assert_eq!(kept.len(), draws);
    assert!(kept.windows(2).all(|w| w[0] <= w[1]), "sorted");
    let mut counts = vec![0usize; weights.len()];
    for k in kept {
        counts[k] += 1;
    }
    let total: f64 = weights.iter().sum();
    let mut stat = 0.0;
    let mut categories = 0;
    for (c, w) in counts.iter().zip(weights) {
        if *w == 0.0 {
            assert_eq!(*c, 0, "zero-weight candidate drawn");
            continue;
        }
        let expected = draws as f64 * w / total;
        stat += (*c as f64 - expected).powi(2) / expected;
        categories += 1;
    }
    let critical = ChiSquared::new((categories - 1) as f64)
        .unwrap()
        .inverse_cdf(0.999);
    assert!(
        stat < critical,
        "chi-square {stat} >= {critical} (weights {weights:?}, counts {counts:?})"
    );
}

#[test]
fn prune_samples_in_proportion_to_the_weights() {
    chi_square_ok(&[0.5, 0.25, 0.125, 0.0625, 0.0625, 0.0], 20_000, 1);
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
    chi_square_ok(&w, 50_000, 2);
}

/// The test has power: drawing from uniform weights and testing against skewed ones fails.
#[test]
fn the_chi_square_check_rejects_wrong_proportions() {
    let mut rng = PlanRng::seed_from_u64(3);
    let kept = sample_with_replacement(&[0.25; 4], 20_000, &mut rng);
    let claimed = [0.4, 0.2, 0.2, 0.2];
    let mut counts = [0usize; 4];
    kept.iter().for_each(|k| counts[*k] += 1);
    let stat: f64 = counts
        .iter()
        .zip(claimed)
        .map(|(c, p)| (*c as f64 - 20_000.0 * p).powi(2) / (20_000.0 * p))
        .sum();
    assert!(stat > ChiSquared::new(3.0).unwrap().inverse_cdf(0.999));
}
