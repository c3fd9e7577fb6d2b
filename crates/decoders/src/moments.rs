//! Moments of the reward and value heads: the expectation and variance of a token's softmax
//! over the bin centres, with the stop column dropped *without renormalising* (TT's rule,
//! applied to the variance as well).

/// Bin centres of the reward and value dimensions, and the calibration temperatures that PBS
/// applies to their logits. Beam search (TT) always uses temperature 1: TT has no temperature.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueHeads {
    reward_centres: Vec<f64>,
    value_centres: Vec<f64>,
    reward_temperature: f64,
    value_temperature: f64,
}

/// Mean and variance of one head's distribution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Moments {
    /// `sum_i p_i c_i` over the `V` bins.
    pub mean: f64,
    /// `sum_i p_i (c_i - mean)^2` over the `V` bins.
    pub variance: f64,
}

impl ValueHeads {
    /// Heads with the given `V` bin centres each, uncalibrated (temperatures 1).
    pub fn new(reward_centres: Vec<f64>, value_centres: Vec<f64>) -> Self {
        Self {
            reward_centres,
            value_centres,
            reward_temperature: 1.0,
            value_temperature: 1.0,
        }
    }

    /// Heads from the `V + 1` bin edges of the reward and value dimensions (centres are edge
    /// midpoints, TT's `reconstruct`).
    pub fn from_edges(reward_edges: &[f64], value_edges: &[f64]) -> Self {
        let mids = |e: &[f64]| e.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect();
        Self::new(mids(reward_edges), mids(value_edges))
    }

    /// Sets the calibration temperatures (from the model metadata); `None` if either is not
    /// finite and positive.
    pub fn with_temperatures(mut self, reward: f64, value: f64) -> Option<Self> {
        let ok = |t: f64| t.is_finite() && t > 0.0;
        if !ok(reward) || !ok(value) {
            return None;
        }
        self.reward_temperature = reward;
        self.value_temperature = value;
        Some(self)
    }

    /// The calibration temperatures `(reward, value)`.
    pub fn temperatures(&self) -> (f64, f64) {
        (self.reward_temperature, self.value_temperature)
    }

    /// Number of bins `V` (of the reward head).
    pub fn vocab_size(&self) -> usize {
        self.reward_centres.len()
    }

    /// Moments of the reward head at `temperature`.
    pub fn reward(&self, logits: &[f32], temperature: f64) -> Moments {
        moments(logits, &self.reward_centres, temperature)
    }

    /// Moments of the value head at `temperature`.
    pub fn value(&self, logits: &[f32], temperature: f64) -> Moments {
        moments(logits, &self.value_centres, temperature)
    }
}

/// Moments of `softmax(logits / temperature)` (all `V + 1` entries) over `centres` (`V`).
pub fn moments(logits: &[f32], centres: &[f64], temperature: f64) -> Moments {
    let inv = 1.0 / temperature;
    let max = logits
        .iter()
        .map(|x| f64::from(*x) * inv)
        .fold(f64::NEG_INFINITY, f64::max);
    let mut e: Vec<f64> = logits.iter().map(|x| f64::from(*x) * inv - max).collect();
    crate::exp::exp_in_place(&mut e);
    let mut z = 0.0;
    let mut s1 = 0.0;
    for (i, e) in e.iter().enumerate() {
        z += e;
        if let Some(c) = centres.get(i) {
            s1 += e * c;
        }
    }
    let mean = s1 / z;
    let mut s2 = 0.0;
    for (e, c) in e.iter().zip(centres) {
        s2 += e * (c - mean) * (c - mean);
    }
    Moments {
        mean,
        variance: s2 / z,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Against the closed form: logits (ln .2, ln .3, ln .4, ln .1 stop), centres (1, 2, 3):
    // E = .2 + .6 + 1.2 = 2.0, Var = .2*1 + .3*0 + .4*1 = 0.6 (stop dropped, no renormalising).
    #[test]
    fn drops_stop_without_renormalising() {
        let l: Vec<f32> = [0.2f32, 0.3, 0.4, 0.1].iter().map(|p| p.ln()).collect();
        let m = moments(&l, &[1.0, 2.0, 3.0], 1.0);
        assert!((m.mean - 2.0).abs() < 1e-6, "{m:?}");
        assert!((m.variance - 0.6).abs() < 1e-6, "{m:?}");
        // Temperature 2 on logits ln p gives weights sqrt(p).
        let m = moments(&l, &[1.0, 2.0, 3.0], 2.0);
        let w = [0.2f64.sqrt(), 0.3f64.sqrt(), 0.4f64.sqrt(), 0.1f64.sqrt()];
        let z: f64 = w.iter().sum();
        let mean = (w[0] + 2.0 * w[1] + 3.0 * w[2]) / z;
        assert!((m.mean - mean).abs() < 1e-6);
    }
}
