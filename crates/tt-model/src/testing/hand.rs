//! The hand-computable model of the decoder tests (the framework's and a user crate's alike).
//!
//! Layout K = 1, M = 1, V = 4 (D = 4). Next-token rules (`peaked(bin, h)`: logit `h` on `bin`,
//! 0 on the other bins, -30 on stop):
//! - observation: `peaked((a + 1) % 4, 6)` with `a` the previous transition's action;
//! - action: logits `ln(0.1, 0.2, 0.32, 0.38)` ([`ACTION_P`]), stop -30. TT's cdf filter at 0.6
//!   keeps only actions 2 and 3 (sorted cumsum 0, 0.1, 0.3, 0.62: the cut is 0.2);
//! - reward: `peaked(REWARD[s][a], HEIGHT)`; value: `peaked(VALUE[s][a], HEIGHT)`.
//!
//! Reward bin centres 0.5, 1.5, 2.5, 3.5 and value bin centres 5, 15, 25, 35 are the tests'
//! choice ([`REWARD_CENTRES`], [`VALUE_CENTRES`]).

use std::sync::Arc;

use super::{peaked, ClosedFormModel, LogitFn};
use crate::Layout;

/// The reward bin of (observation, action).
pub const REWARD: [[usize; 4]; 4] = [[3, 3, 0, 3], [1, 1, 1, 1], [2, 2, 2, 2], [3, 3, 0, 3]];
/// The value bin of (observation, action).
pub const VALUE: [[usize; 4]; 4] = [[3, 3, 3, 0], [1, 1, 1, 1], [2, 2, 2, 2], [3, 3, 0, 2]];
/// The peak logit of the reward and value rows.
pub const HEIGHT: f64 = 2.0;
/// The action probabilities (the stop token's `e^-30` aside).
pub const ACTION_P: [f64; 4] = [0.1, 0.2, 0.32, 0.38];
/// Reward bin centres.
pub const REWARD_CENTRES: [f64; 4] = [0.5, 1.5, 2.5, 3.5];
/// Value bin centres.
pub const VALUE_CENTRES: [f64; 4] = [5.0, 15.0, 25.0, 35.0];

/// K = 1, M = 1, V = 4.
pub fn layout() -> Layout {
    Layout {
        observation_dim: 1,
        action_dim: 1,
        vocab_size: 4,
    }
}

fn action_logits(out: &mut [f32]) {
    for (x, p) in out.iter_mut().zip(ACTION_P) {
        *x = (p as f32).ln();
    }
    out[4] = -30.0;
}

/// The next-token rules above.
pub fn rule() -> LogitFn {
    Arc::new(|w, dim, out| {
        let n = w.len();
        match dim {
            0 => peaked(out, (w[n - 3] as usize + 1) % 4, 6.0),
            1 => action_logits(out),
            2 => peaked(
                out,
                REWARD[w[n - 2] as usize][w[n - 1] as usize],
                HEIGHT as f32,
            ),
            _ => peaked(
                out,
                VALUE[w[n - 3] as usize][w[n - 2] as usize],
                HEIGHT as f32,
            ),
        }
    })
}

/// A fresh model with these rules.
pub fn model() -> ClosedFormModel {
    ClosedFormModel::new(layout(), rule())
}
