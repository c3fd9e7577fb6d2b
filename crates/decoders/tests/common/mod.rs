//! The hand-computable test model shared by the decoder tests.
//!
//! Layout K = 1, M = 1, V = 4 (D = 4). Next-token rules (`peaked(bin, h)`: logit `h` on `bin`,
//! 0 on the other bins, -30 on stop):
//! - observation: `peaked((a + 1) % 4, 6)` with `a` the previous transition's action;
//! - action: logits `ln(0.1, 0.2, 0.32, 0.38)`, stop -30. TT's cdf filter at 0.6 keeps only
//!   actions 2 and 3 (sorted cumsum 0, 0.1, 0.3, 0.62: the cut is 0.2);
//! - reward: `peaked(REWARD[s][a], 2)`; value: `peaked(VALUE[s][a], 2)`.
//!
//! Reward bin centres 0.5, 1.5, 2.5, 3.5; value bin centres 5, 15, 25, 35.
#![allow(dead_code)]

use decoders::ValueHeads;
use std::sync::Arc;
use tt_model::testing::{peaked, ClosedFormModel, LogitFn};
use tt_model::Layout;

pub const REWARD: [[usize; 4]; 4] = [[3, 3, 0, 3], [1, 1, 1, 1], [2, 2, 2, 2], [3, 3, 0, 3]];
pub const VALUE: [[usize; 4]; 4] = [[3, 3, 3, 0], [1, 1, 1, 1], [2, 2, 2, 2], [3, 3, 0, 2]];
pub const HEIGHT: f64 = 2.0;
pub const REWARD_CENTRES: [f64; 4] = [0.5, 1.5, 2.5, 3.5];
pub const VALUE_CENTRES: [f64; 4] = [5.0, 15.0, 25.0, 35.0];

pub fn layout() -> Layout {
    Layout {
        observation_dim: 1,
        action_dim: 1,
        vocab_size: 4,
    }
}

pub fn heads() -> ValueHeads {
    ValueHeads::new(REWARD_CENTRES.to_vec(), VALUE_CENTRES.to_vec())
}

fn action_logits(out: &mut [f32]) {
    for (x, p) in out.iter_mut().zip([0.1f32, 0.2, 0.32, 0.38]) {
        *x = p.ln();
    }
    out[4] = -30.0;
}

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

pub fn model() -> ClosedFormModel {
    ClosedFormModel::new(layout(), rule())
}

/// Closed-form expectation of `peaked(bin, HEIGHT)` over `centres`, stop dropped without
/// renormalising: `(e^h c_bin + sum_{i != bin} c_i) / (e^h + 3 + e^-30)`.
pub fn expectation(bin: usize, centres: &[f64; 4]) -> f64 {
    let z = HEIGHT.exp() + 3.0 + (-30f64).exp();
    let others: f64 = centres
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != bin)
        .map(|(_, c)| c)
        .sum();
    (HEIGHT.exp() * centres[bin] + others) / z
}

pub fn er(s: usize, a: usize) -> f64 {
    expectation(REWARD[s][a], &REWARD_CENTRES)
}

pub fn ev(s: usize, a: usize) -> f64 {
    expectation(VALUE[s][a], &VALUE_CENTRES)
}

pub fn table(text: &str) -> toml::Table {
    text.parse().expect("test TOML parses")
}
