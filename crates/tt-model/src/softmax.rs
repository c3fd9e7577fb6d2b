//! The token-level softmax the decoders use, with a temperature.

/// Writes `softmax(logits / temperature)` into `out` (same length). Subtracts the maximum first
/// so that large logits (and TT's `-1000` filtered entries) stay finite; `-inf` entries get
/// probability 0. A non-positive or non-finite temperature is the caller's bug and panics in
/// debug builds; decoders validate temperatures when they are configured.
pub fn softmax_into(logits: &[f32], temperature: f32, out: &mut [f32]) {
    debug_assert_eq!(logits.len(), out.len());
    debug_assert!(temperature.is_finite() && temperature > 0.0);
    let inv_t = 1.0 / temperature;
    let max = logits.iter().fold(f32::NEG_INFINITY, |m, &x| m.max(x)) * inv_t;
    let mut sum = 0.0f32;
    for (o, &x) in out.iter_mut().zip(logits) {
        let e = (x * inv_t - max).exp();
        *o = e;
        sum += e;
    }
    let inv_sum = 1.0 / sum;
    for o in out.iter_mut() {
        *o *= inv_sum;
    }
}

/// `softmax(logits / temperature)` as a new vector; see [`softmax_into`].
pub fn softmax(logits: &[f32], temperature: f32) -> Vec<f32> {
    let mut out = vec![0.0; logits.len()];
    softmax_into(logits, temperature, &mut out);
    out
}

/// `log softmax(logits / temperature)`, for scoring beams by log-likelihood.
pub fn log_softmax(logits: &[f32], temperature: f32) -> Vec<f32> {
    let inv_t = 1.0 / temperature;
    let max = logits.iter().fold(f32::NEG_INFINITY, |m, &x| m.max(x)) * inv_t;
    let lse = logits
        .iter()
        .map(|&x| (x * inv_t - max).exp())
        .sum::<f32>()
        .ln()
        + max;
    logits.iter().map(|&x| x * inv_t - lse).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_definition() {
        // Compared against the textbook definition evaluated in f64.
        let l = [1.0f32, 2.0, -3.0, 0.5];
        for t in [0.5f32, 1.0, 2.0] {
            let z: f64 = l.iter().map(|&x| (f64::from(x) / f64::from(t)).exp()).sum();
            let p = softmax(&l, t);
            let lp = log_softmax(&l, t);
            for i in 0..l.len() {
                let want = (f64::from(l[i]) / f64::from(t)).exp() / z;
                assert!((f64::from(p[i]) - want).abs() < 1e-6);
                assert!((f64::from(lp[i]) - want.ln()).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn large_and_infinite_logits() {
        let p = softmax(&[1000.0, 999.0, f32::NEG_INFINITY, -1000.0], 1.0);
        assert!(p.iter().all(|x| x.is_finite()));
        assert_eq!(p[2], 0.0);
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6);
    }
}
