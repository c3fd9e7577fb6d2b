//! The closed-form test model of the decoder tests, the same rules as the framework's own
//! decoder tests (`crates/decoders/tests/common/mod.rs`), and helpers to plan on it.
//!
//! Layout K = 1, M = 1, V = 4 (D = 4). Next-token rules (`peaked(bin, h)`: logit `h` on `bin`,
//! 0 on the other bins, -30 on stop):
//! - observation: `peaked((a + 1) % 4, 6)` with `a` the previous transition's action;
//! - action: logits `ln(0.1, 0.2, 0.32, 0.38)`, stop -30. TT's cdf filter at 0.6 keeps only
//!   actions 2 and 3;
//! - reward: `peaked(REWARD[s][a], 2)`; value: `peaked(VALUE[s][a], 2)`.
#![allow(dead_code)]

use decoders::{Decoder, PlanDiagnostics, PlanRng, ValueHeads};
use rand::SeedableRng;
use std::sync::Arc;
use tt_model::testing::{peaked, ClosedFormModel, LogitFn};
use tt_model::{Layout, Token};

pub const REWARD: [[usize; 4]; 4] = [[3, 3, 0, 3], [1, 1, 1, 1], [2, 2, 2, 2], [3, 3, 0, 3]];
pub const VALUE: [[usize; 4]; 4] = [[3, 3, 3, 0], [1, 1, 1, 1], [2, 2, 2, 2], [3, 3, 0, 2]];
/// The action probabilities (the stop token's `e^-30` aside).
pub const ACTION_P: [f64; 4] = [0.1, 0.2, 0.32, 0.38];

pub fn layout() -> Layout {
    Layout {
        observation_dim: 1,
        action_dim: 1,
        vocab_size: 4,
    }
}

pub fn heads() -> ValueHeads {
    ValueHeads::new(vec![0.5, 1.5, 2.5, 3.5], vec![5.0, 15.0, 25.0, 35.0])
}

fn action_logits(out: &mut [f32]) {
    for (x, p) in out.iter_mut().zip(ACTION_P) {
        *x = (p as f32).ln();
    }
    out[4] = -30.0;
}

pub fn rule() -> LogitFn {
    Arc::new(|w, dim, out| {
        let n = w.len();
        match dim {
            0 => peaked(out, (w[n - 3] as usize + 1) % 4, 6.0),
            1 => action_logits(out),
            2 => peaked(out, REWARD[w[n - 2] as usize][w[n - 1] as usize], 2.0),
            _ => peaked(out, VALUE[w[n - 3] as usize][w[n - 2] as usize], 2.0),
        }
    })
}

pub fn model() -> ClosedFormModel {
    ClosedFormModel::new(layout(), rule())
}

/// A decoder of `kind` from this crate's registry with the parameters written in `params`.
pub fn decoder(kind: &str, params: &str) -> Box<dyn Decoder> {
    let registry = stochastic_beam::registry().unwrap();
    let table: toml::Table = params.parse().expect("test TOML parses");
    let resolved = registry.resolve(kind, &table).unwrap();
    registry.build(kind, &resolved).unwrap()
}

/// One plan from the prefix `[0]` at `seed`, with the model left as the last step leaves it:
/// row `c` holds candidate `c`'s tokens (its value token aside).
pub fn plan(
    decoder: &mut dyn Decoder,
    seed: u64,
) -> (ClosedFormModel, Vec<Token>, PlanDiagnostics) {
    let mut m = model();
    let mut rng = PlanRng::seed_from_u64(seed);
    let (plan, diag) = decoder.plan(&mut m, &heads(), &[0], &mut rng).unwrap();
    (m, plan.tokens, diag)
}

/// `log softmax(row)[token]` over the whole row, stop column included.
pub fn log_softmax(row: &[f32], token: usize) -> f64 {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let sum: f64 = row.iter().map(|x| (f64::from(*x) - max).exp()).sum();
    f64::from(row[token]) - max - sum.ln()
}
