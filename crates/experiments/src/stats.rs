//! Statistics for reports: mean and sample std, Welch's t-test, and a seeded bootstrap
//! interval for a difference of means.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use statrs::distribution::{ContinuousCDF, StudentsT};

/// Arithmetic mean (NaN for an empty slice).
pub fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len() as f64
}

/// Pearson correlation of `a` and `b` (NaN when either is constant, they differ in length,
/// or have fewer than two values).
pub fn pearson(a: &[f64], b: &[f64]) -> f64 {
    if a.len() != b.len() || a.len() < 2 {
        return f64::NAN;
    }
    let (ma, mb) = (mean(a), mean(b));
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    if va > 0.0 && vb > 0.0 {
        cov / (va * vb).sqrt()
    } else {
        f64::NAN
    }
}

/// Sample standard deviation (n - 1 denominator; 0 for one value), as the paper's ± columns.
pub fn std(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return 0.0;
    }
    let m = mean(x);
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
}

/// Result of Welch's unequal-variance t-test of `mean(a) - mean(b)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Welch {
    /// t statistic.
    pub t: f64,
    /// Welch-Satterthwaite degrees of freedom.
    pub df: f64,
    /// Two-sided p-value.
    pub p: f64,
}

/// Welch's t-test; `None` when a group has fewer than two values or both have zero variance
/// (the test is undefined, and a report says so instead of printing a number).
pub fn welch(a: &[f64], b: &[f64]) -> Option<Welch> {
    if a.len() < 2 || b.len() < 2 {
        return None;
    }
    let (va, vb) = (
        std(a).powi(2) / a.len() as f64,
        std(b).powi(2) / b.len() as f64,
    );
    let se2 = va + vb;
    if se2 <= 0.0 {
        return None;
    }
    let t = (mean(a) - mean(b)) / se2.sqrt();
    let df = se2 * se2 / (va * va / (a.len() - 1) as f64 + vb * vb / (b.len() - 1) as f64);
    let dist = StudentsT::new(0.0, 1.0, df).ok()?;
    // The survival function, not `1 - cdf`: the latter rounds every p below ~1e-16 to 0.
    let p = 2.0 * dist.sf(t.abs());
    Some(Welch {
        t,
        df,
        p: p.clamp(0.0, 1.0),
    })
}

/// Percentile bootstrap interval of `mean(a) - mean(b)` at `confidence`, resampling each
/// group with replacement `samples` times from a ChaCha8 stream seeded by `seed`.
pub fn bootstrap_diff(
    a: &[f64],
    b: &[f64],
    samples: usize,
    confidence: f64,
    seed: u64,
) -> Option<(f64, f64)> {
    bootstrap_avg_diff(&[(a, b)], samples, confidence, seed)
}

/// Stratified version for Table 1's average row: the interval of the mean over strata
/// (datasets) of `mean(a_k) - mean(b_k)`, resampling within each stratum.
pub fn bootstrap_avg_diff(
    strata: &[(&[f64], &[f64])],
    samples: usize,
    confidence: f64,
    seed: u64,
) -> Option<(f64, f64)> {
    if strata.is_empty() || strata.iter().any(|(a, b)| a.is_empty() || b.is_empty()) || samples == 0
    {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let resample = |x: &[f64], rng: &mut ChaCha8Rng| {
        let n = x.len();
        (0..n).map(|_| x[rng.random_range(0..n)]).sum::<f64>() / n as f64
    };
    let k = strata.len() as f64;
    let mut diffs: Vec<f64> = (0..samples)
        .map(|_| {
            strata
                .iter()
                .map(|(a, b)| resample(a, &mut rng) - resample(b, &mut rng))
                .sum::<f64>()
                / k
        })
        .collect();
    diffs.sort_by(f64::total_cmp);
    let tail = (1.0 - confidence) / 2.0;
    Some((quantile(&diffs, tail), quantile(&diffs, 1.0 - tail)))
}

/// Linear-interpolated quantile of sorted data.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

#[cfg(test)]
mod tests {
    #[test]
    fn pearson_by_hand() {
        // Hand-computed: deviations (-1.5, -0.5, 0.5, 1.5) and (-1.5, 0.5, -0.5, 1.5): cov 4,
        // variances 5 and 5, r = 0.8; constant input has no correlation.
        assert!((super::pearson(&[1.0, 2.0, 3.0, 4.0], &[1.0, 3.0, 2.0, 4.0]) - 0.8).abs() < 1e-12);
        assert!(super::pearson(&[1.0, 1.0], &[1.0, 2.0]).is_nan());
    }

    use super::*;

    #[test]
    fn mean_and_std_match_hand_values() {
        // 2, 4, 4, 4, 5, 5, 7, 9: mean 5, sum of squares 32, sample var 32/7.
        let x = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0];
        assert_eq!(mean(&x), 5.0);
        assert!((std(&x) - (32.0f64 / 7.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn welch_matches_scipy() {
        // scipy 1.17.1: stats.ttest_ind(a, b, equal_var=False) ->
        // statistic=-2.225512039969852, pvalue=0.035484530830010394, df=24.524634944257343
        let a = [19.8, 20.4, 19.6, 17.8, 18.5, 18.9, 18.3, 18.9, 19.5, 22.0];
        let b = [
            28.2, 26.6, 20.1, 23.3, 25.2, 22.1, 17.7, 27.6, 20.6, 13.7, 23.2, 17.5, 20.6, 18.0,
            23.9, 21.6, 24.3, 20.4, 23.9, 13.3,
        ];
        let w = welch(&a, &b).unwrap();
        assert!((w.t - -2.225512039969852).abs() < 1e-9, "{w:?}");
        assert!((w.df - 24.524634944257343).abs() < 1e-9, "{w:?}");
        assert!((w.p - 0.035484530830010394).abs() < 1e-7, "{w:?}");
    }

    #[test]
    fn welch_df2_matches_closed_form() {
        // Two pairs with equal spread give df = 2; check against the closed-form t(2) CDF:
        // P(|T| > t) = 1 - t / sqrt(2 + t^2).
        let w = welch(&[0.0, 2.0], &[3.0, 5.0]).unwrap();
        assert!((w.df - 2.0).abs() < 1e-12);
        let t = w.t.abs();
        assert!(
            (w.p - (1.0 - t / (2.0 + t * t).sqrt())).abs() < 1e-10,
            "{w:?}"
        );
    }

    #[test]
    fn welch_keeps_tiny_p_values() {
        // Well-separated groups, where `2 * (1 - cdf)` gives exactly 0. Against scipy 1.17.1:
        // stats.ttest_ind(a, b, equal_var=False) -> statistic=199.39219712882962,
        // pvalue=5.1213976221123487e-20, df=10.42803293324075.
        let a = [20.0, 20.1, 19.9, 20.2, 19.8, 20.05];
        let b = [0.0, 0.3, -0.1, 0.2, -0.2, 0.1, -0.3];
        let w = welch(&a, &b).unwrap();
        assert!((w.t - 199.39219712882962).abs() < 1e-9, "{w:?}");
        assert!((w.df - 10.42803293324075).abs() < 1e-9, "{w:?}");
        assert!((w.p / 5.1213976221123487e-20 - 1.0).abs() < 1e-6, "{w:?}");
        // df = 2 against the closed form of the t(2) tail without cancellation:
        // P(|T| > t) = 1 - t / s = 2 / (s (s + t)), s = sqrt(2 + t^2); here t = 1e9 / sqrt(2),
        // so p = 2e-18 to double precision.
        let w = welch(&[0.0, 2.0], &[1e9, 1e9 + 2.0]).unwrap();
        assert!((w.df - 2.0).abs() < 1e-12, "{w:?}");
        let t = w.t.abs();
        let s = (2.0 + t * t).sqrt();
        let exact = 2.0 / (s * (s + t));
        assert!(exact < 1e-17);
        assert!((w.p / exact - 1.0).abs() < 1e-9, "{w:?} vs {exact}");
    }

    #[test]
    fn bootstrap_is_seeded_and_near_normal_theory() {
        let a: Vec<f64> = (0..200).map(|i| ((i * 37) % 101) as f64 / 10.0).collect();
        let b: Vec<f64> = (0..200)
            .map(|i| ((i * 53) % 97) as f64 / 10.0 + 1.0)
            .collect();
        let ci = bootstrap_diff(&a, &b, 4000, 0.95, 7).unwrap();
        assert_eq!(ci, bootstrap_diff(&a, &b, 4000, 0.95, 7).unwrap());
        // Normal-theory interval: diff ± 1.96 * se (plug-in variances); the percentile
        // bootstrap agrees to within sampling error for n = 200.
        let d = mean(&a) - mean(&b);
        let se = (std(&a).powi(2) / 200.0 + std(&b).powi(2) / 200.0).sqrt();
        assert!(
            (ci.0 - (d - 1.96 * se)).abs() < 0.15 * se * 1.96,
            "{ci:?} vs {d} ± {}",
            1.96 * se
        );
        assert!(
            (ci.1 - (d + 1.96 * se)).abs() < 0.15 * se * 1.96,
            "{ci:?} vs {d} ± {}",
            1.96 * se
        );
        // Constant groups: the interval collapses to the exact difference.
        assert_eq!(
            bootstrap_diff(&[3.0; 5], &[1.0; 4], 100, 0.9, 1),
            Some((2.0, 2.0))
        );
        // Stratified: constant strata give the exact average difference (2 and 4 -> 3).
        let strata: [(&[f64], &[f64]); 2] = [(&[3.0; 3], &[1.0; 2]), (&[5.0; 2], &[1.0; 4])];
        assert_eq!(bootstrap_avg_diff(&strata, 100, 0.9, 1), Some((3.0, 3.0)));
    }
}
