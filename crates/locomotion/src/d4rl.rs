//! D4RL score normalisation, so every report states returns on the scale the literature uses
//! (0 = random policy, 100 = D4RL's expert).

use crate::id::EnvFamily;

/// D4RL's reference returns of a family (from d4rl's `infos.py`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct D4rlReference {
    /// Return of a random policy.
    pub random: f64,
    /// Return of D4RL's expert policy.
    pub expert: f64,
}

/// The reference returns D4RL normalises with.
pub fn d4rl_reference(family: EnvFamily) -> D4rlReference {
    match family {
        EnvFamily::HalfCheetah => D4rlReference {
            random: -280.178953,
            expert: 12135.0,
        },
        EnvFamily::Hopper => D4rlReference {
            random: -20.272305,
            expert: 3234.3,
        },
        EnvFamily::Walker2d => D4rlReference {
            random: 1.629008,
            expert: 4592.3,
        },
    }
}

/// `100 * (return - random) / (expert - random)`.
pub fn d4rl_normalized_score(family: EnvFamily, raw_return: f64) -> f64 {
    let r = d4rl_reference(family);
    100.0 * (raw_return - r.random) / (r.expert - r.random)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Compared against the formula of D4RL's `get_normalized_score` and its published
    /// constants (trajectory-transformer.md).
    #[test]
    fn reference_points_map_to_0_and_100() {
        for f in EnvFamily::ALL {
            let r = d4rl_reference(f);
            assert!(d4rl_normalized_score(f, r.random).abs() < 1e-12);
            assert!((d4rl_normalized_score(f, r.expert) - 100.0).abs() < 1e-12);
        }
        // TT's reported HalfCheetah-medium-expert return ~ 11,000 -> ~ 90.8.
        let s = d4rl_normalized_score(EnvFamily::HalfCheetah, 11000.0);
        assert!((s - 100.0 * (11000.0 + 280.178953) / (12135.0 + 280.178953)).abs() < 1e-12);
        let hop = d4rl_normalized_score(EnvFamily::Hopper, 1000.0);
        assert!((hop - 31.35).abs() < 0.01, "{hop}");
    }
}
