//! The constants that make each task Gymnasium's task: model file, frame skip, reward weights,
//! reset noise, health rule. Kept in one table so a difference between v4 and v5 is one line.

use crate::id::{EnvFamily, EnvId, EnvVersion};

/// How the reset perturbs the initial state (Gymnasium's `reset_model`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum ResetNoise {
    /// qpos + U(-s, s), qvel + s * N(0, 1) (HalfCheetah).
    UniformPosNormalVel(f64),
    /// qpos + U(-s, s), qvel + U(-s, s) (Hopper, Walker2d).
    Uniform(f64),
}

/// When a hopper or walker counts as standing (Gymnasium's `is_healthy`). All bounds strict.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct HealthRule {
    /// Open interval for the torso height `qpos[1]`.
    pub z_range: (f64, f64),
    /// Open interval for the torso angle `qpos[2]`.
    pub angle_range: (f64, f64),
    /// Open interval every entry of `(qpos ++ qvel)[2..]` must lie in (Hopper only).
    pub state_range: Option<(f64, f64)>,
}

impl HealthRule {
    /// Gymnasium's test, written with the same strict comparisons so NaN counts as unhealthy.
    pub fn is_healthy(&self, qpos: &[f64], qvel: &[f64]) -> bool {
        let (z, angle) = (qpos[1], qpos[2]);
        let inside = |x: f64, (lo, hi): (f64, f64)| lo < x && x < hi;
        let state_ok = match self.state_range {
            None => true,
            Some(range) => qpos[2..]
                .iter()
                .chain(qvel.iter())
                .all(|&x| inside(x, range)),
        };
        state_ok && inside(z, self.z_range) && inside(angle, self.angle_range)
    }
}

/// Everything that distinguishes one task from another.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TaskSpec {
    /// File name inside Gymnasium's asset directory.
    pub xml_file: &'static str,
    /// MuJoCo steps per environment step.
    pub frame_skip: usize,
    /// Weight of `sum(a^2)` in the reward.
    pub ctrl_cost_weight: f64,
    /// Reset perturbation.
    pub reset_noise: ResetNoise,
    /// `None`: never terminates.
    pub health: Option<HealthRule>,
    /// v4 pays the healthy reward on every step, the terminating one included.
    pub healthy_reward_always: bool,
    /// Observation clips `qvel` to `[-c, c]` (Hopper, Walker2d).
    pub obs_qvel_clip: Option<f64>,
    /// Number of actuators the model must have.
    pub action_dim: usize,
    /// `nq`, `nv` the model must have.
    pub nq: usize,
    /// See `nq`.
    pub nv: usize,
}

/// Gymnasium's defaults of HalfCheetah / Hopper / Walker2d, `-v4` and `-v5`.
pub(crate) fn task_spec(id: EnvId) -> TaskSpec {
    let v4 = id.version == EnvVersion::V4;
    match id.family {
        EnvFamily::HalfCheetah => TaskSpec {
            xml_file: "half_cheetah.xml",
            frame_skip: 5,
            ctrl_cost_weight: 0.1,
            reset_noise: ResetNoise::UniformPosNormalVel(0.1),
            health: None,
            healthy_reward_always: false,
            obs_qvel_clip: None,
            action_dim: 6,
            nq: 9,
            nv: 9,
        },
        EnvFamily::Hopper => TaskSpec {
            xml_file: "hopper.xml",
            frame_skip: 4,
            ctrl_cost_weight: 1e-3,
            reset_noise: ResetNoise::Uniform(5e-3),
            health: Some(HealthRule {
                z_range: (0.7, f64::INFINITY),
                angle_range: (-0.2, 0.2),
                state_range: Some((-100.0, 100.0)),
            }),
            healthy_reward_always: v4,
            obs_qvel_clip: Some(10.0),
            action_dim: 3,
            nq: 6,
            nv: 6,
        },
        EnvFamily::Walker2d => TaskSpec {
            xml_file: if v4 {
                "walker2d.xml"
            } else {
                "walker2d_v5.xml"
            },
            frame_skip: 4,
            ctrl_cost_weight: 1e-3,
            reset_noise: ResetNoise::Uniform(5e-3),
            health: Some(HealthRule {
                z_range: (0.8, 2.0),
                angle_range: (-1.0, 1.0),
                state_range: None,
            }),
            healthy_reward_always: v4,
            obs_qvel_clip: Some(10.0),
            action_dim: 6,
            nq: 9,
            nv: 9,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn health_is_strict_and_nan_is_unhealthy() {
        let rule = task_spec(EnvId::new(EnvFamily::Walker2d, EnvVersion::V5))
            .health
            .unwrap();
        let qvel = [0.0; 9];
        let mut qpos = [0.0; 9];
        qpos[1] = 1.25;
        assert!(rule.is_healthy(&qpos, &qvel));
        qpos[1] = 0.8;
        assert!(!rule.is_healthy(&qpos, &qvel), "bound is strict");
        qpos[1] = f64::NAN;
        assert!(!rule.is_healthy(&qpos, &qvel));
    }

    #[test]
    fn hopper_checks_the_state_range_from_index_two() {
        let rule = task_spec(EnvId::new(EnvFamily::Hopper, EnvVersion::V5))
            .health
            .unwrap();
        let mut qpos = [0.0, 1.25, 0.0, 0.0, 0.0, 0.0];
        let mut qvel = [0.0; 6];
        qvel[0] = 150.0; // index 6 of the state vector: checked
        assert!(!rule.is_healthy(&qpos, &qvel));
        qvel[0] = 0.0;
        qpos[0] = 150.0; // index 0: not checked
        assert!(rule.is_healthy(&qpos, &qvel));
    }
}
