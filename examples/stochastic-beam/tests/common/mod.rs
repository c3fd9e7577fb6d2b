//! The framework's hand-computable test model (`tt_model::testing::hand`, whose documentation
//! has its rules), the same the framework's own decoder tests use, and helpers to plan on it.
#![allow(dead_code, unused_imports)]

use decoders::{Decoder, PlanDiagnostics, PlanRng, ValueHeads};
use rand::SeedableRng;
pub use tt_model::testing::hand::{
    layout, model, rule, ACTION_P, REWARD, REWARD_CENTRES, VALUE, VALUE_CENTRES,
};
use tt_model::testing::ClosedFormModel;
use tt_model::Token;

pub fn heads() -> ValueHeads {
    ValueHeads::new(REWARD_CENTRES.to_vec(), VALUE_CENTRES.to_vec())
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
