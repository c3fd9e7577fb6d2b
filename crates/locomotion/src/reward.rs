//! The control cost, in the two precisions Gymnasium computes it in. NumPy squares and sums a
//! float32 action in float32 (left to right for these short vectors) and multiplies by the
//! weight as float32; a float64 action stays float64. Matching that is what makes rewards equal
//! bit for bit.

/// `weight * sum(a^2)` in float64, summed left to right from zero.
pub(crate) fn control_cost_f64(weight: f64, action: &[f64]) -> f64 {
    weight * action.iter().fold(0.0, |acc, &a| acc + a * a)
}

/// `weight * sum(a^2)` in float32 (weight rounded to float32), widened to float64.
pub(crate) fn control_cost_f32(weight: f64, action: &[f32]) -> f64 {
    let sum = action.iter().fold(0.0f32, |acc, &a| acc + a * a);
    f64::from(weight as f32 * sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_cost_rounds_like_float32() {
        // 0.1 is not representable; float32 and float64 products differ.
        let a = [0.3f32, -0.7, 0.11, 0.9, -0.2, 0.5];
        let wide: Vec<f64> = a.iter().map(|&x| f64::from(x)).collect();
        let c32 = control_cost_f32(0.1, &a);
        let c64 = control_cost_f64(0.1, &wide);
        assert_ne!(c32, c64);
        assert!((c32 - c64).abs() < 1e-6);
        assert_eq!(c32, f64::from(c32 as f32), "value is a widened float32");
    }
}
