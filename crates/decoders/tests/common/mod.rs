//! The hand-computable test model shared by the decoder tests (`tt_model::testing::hand`, whose
//! documentation has its rules), its value heads and the closed forms of its expectations.
#![allow(dead_code, unused_imports)]

use decoders::ValueHeads;
pub use tt_model::testing::hand::{
    layout, model, rule, HEIGHT, REWARD, REWARD_CENTRES, VALUE, VALUE_CENTRES,
};

pub fn heads() -> ValueHeads {
    ValueHeads::new(REWARD_CENTRES.to_vec(), VALUE_CENTRES.to_vec())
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
