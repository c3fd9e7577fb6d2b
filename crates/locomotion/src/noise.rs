//! Reset noise from the crate's own seeded generator (ChaCha8). Gymnasium draws from NumPy's
//! PCG64; matching that stream is not a goal — the distributions and scales are.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::spec::ResetNoise;

/// Initial `(qpos, qvel)` of an episode: the model's rest state plus noise seeded by `seed`.
pub(crate) fn noisy_initial_state(
    noise: ResetNoise,
    init_qpos: &[f64],
    nv: usize,
    seed: u64,
) -> (Vec<f64>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // As NumPy's uniform(low, high): low + (high - low) * U[0, 1).
    let mut uniform = |scale: f64| -scale + (2.0 * scale) * rng.random::<f64>();
    match noise {
        ResetNoise::Uniform(s) => {
            let qpos = init_qpos.iter().map(|&q| q + uniform(s)).collect();
            let qvel = (0..nv).map(|_| uniform(s)).collect();
            (qpos, qvel)
        }
        ResetNoise::UniformPosNormalVel(s) => {
            let qpos = init_qpos.iter().map(|&q| q + uniform(s)).collect();
            let qvel = (0..nv)
                .map(|_| {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    s * z
                })
                .collect();
            (qpos, qvel)
        }
    }
}
