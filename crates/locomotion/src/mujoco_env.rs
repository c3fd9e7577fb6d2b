//! One locomotion environment on MuJoCo: Gymnasium's `MujocoEnv.step` / `reset` with the
//! task's reward and termination, plus input validation and divergence detection.

use std::sync::Arc;

use mujoco_rs::mujoco_c::mjtWarning;
use mujoco_rs::prelude::{MjData, MjModel};

use crate::env::{Env, EnvSpec, Step, StepOutcome};
use crate::error::EnvError;
use crate::mujoco_model::TaskModel;
use crate::noise::noisy_initial_state;
use crate::reward::{control_cost_f32, control_cost_f64};

/// MuJoCo's `mjMAXVAL`: a control above it makes MuJoCo zero every control of the step.
const MJ_MAXVAL: f64 = 1e10;

/// Warnings MuJoCo raises when the state blows up (it then resets the data silently).
const INSTABILITY_WARNINGS: [mjtWarning; 3] = [
    mjtWarning::mjWARN_BADQPOS,
    mjtWarning::mjWARN_BADQVEL,
    mjtWarning::mjWARN_BADQACC,
];

/// Where the episode stands between calls.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    NotReset,
    Running,
    Ended(StepOutcome),
}

/// HalfCheetah, Hopper or Walker2d (v4 or v5) with its own simulation state.
#[derive(Debug)]
pub struct LocomotionEnv {
    task: Arc<TaskModel>,
    data: MjData<Arc<MjModel>>,
    spec: EnvSpec,
    elapsed: usize,
    phase: Phase,
}

/// An action of either precision, so validation and stepping are written once.
#[derive(Clone, Copy)]
enum ActionRef<'a> {
    F64(&'a [f64]),
    F32(&'a [f32]),
}

impl ActionRef<'_> {
    fn len(self) -> usize {
        match self {
            ActionRef::F64(a) => a.len(),
            ActionRef::F32(a) => a.len(),
        }
    }

    fn get(self, i: usize) -> f64 {
        match self {
            ActionRef::F64(a) => a[i],
            ActionRef::F32(a) => f64::from(a[i]),
        }
    }
}

impl LocomotionEnv {
    pub(crate) fn new(task: Arc<TaskModel>, max_episode_steps: usize) -> Self {
        let data = MjData::new(Arc::clone(&task.model));
        let mut spec = task.spec_template.clone();
        spec.max_episode_steps = max_episode_steps;
        LocomotionEnv {
            task,
            data,
            spec,
            elapsed: 0,
            phase: Phase::NotReset,
        }
    }

    /// The model's rest pose (`qpos0`), which `reset` perturbs; the rest velocity is zero.
    pub fn init_qpos(&self) -> &[f64] {
        &self.task.init_qpos
    }

    /// Gymnasium's `mj_resetData` + `set_state` (`mj_forward`); returns the observation.
    fn start_from(&mut self, qpos: &[f64], qvel: &[f64]) -> Vec<f64> {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.elapsed = 0;
        self.phase = Phase::Running;
        self.observation()
    }

    /// `qpos[1..] ++ qvel`, with `qvel` clipped for Hopper and Walker2d (observation only).
    fn observation(&self) -> Vec<f64> {
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        let mut obs = Vec::with_capacity(self.spec.observation_dim);
        obs.extend_from_slice(&qpos[1..]);
        match self.task.task.obs_qvel_clip {
            Some(c) => obs.extend(qvel.iter().map(|&v| v.clamp(-c, c))),
            None => obs.extend_from_slice(qvel),
        }
        obs
    }

    fn instability_count(&self) -> i64 {
        let warnings = &self.data.ffi().warning;
        INSTABILITY_WARNINGS
            .iter()
            .map(|&w| i64::from(warnings[w as usize].number))
            .sum()
    }

    fn check_action(&self, action: ActionRef<'_>) -> Result<(), EnvError> {
        match self.phase {
            Phase::NotReset => return Err(EnvError::NotReset),
            Phase::Ended(outcome) => return Err(EnvError::EpisodeOver { outcome }),
            Phase::Running => {}
        }
        if action.len() != self.spec.action_dim {
            return Err(EnvError::ActionLength {
                task: self.spec.id.to_string(),
                expected: self.spec.action_dim,
                got: action.len(),
            });
        }
        for i in 0..action.len() {
            let value = action.get(i);
            if !value.is_finite() || value.abs() > MJ_MAXVAL {
                return Err(EnvError::BadAction {
                    index: i,
                    value,
                    limit: MJ_MAXVAL,
                });
            }
        }
        Ok(())
    }

    fn step_any(&mut self, action: ActionRef<'_>) -> Result<Step, EnvError> {
        self.check_action(action)?;
        let task = self.task.task;
        let x_before = self.data.qpos()[0];
        let warnings_before = self.instability_count();
        for (i, c) in self.data.ctrl_mut().iter_mut().enumerate() {
            *c = action.get(i);
        }
        for _ in 0..task.frame_skip {
            self.data.step();
        }
        self.elapsed += 1;

        let finite = self.data.qpos().iter().all(|x| x.is_finite())
            && self.data.qvel().iter().all(|x| x.is_finite());
        if !finite || self.instability_count() != warnings_before {
            tracing::warn!(
                id = %self.spec.id,
                step = self.elapsed,
                "simulation diverged; episode ends"
            );
            self.phase = Phase::Ended(StepOutcome::Diverged);
            return Ok(Step {
                observation: vec![f64::NAN; self.spec.observation_dim],
                reward: f64::NAN,
                terminated: false,
                truncated: false,
                outcome: StepOutcome::Diverged,
            });
        }

        let x_after = self.data.qpos()[0];
        let x_velocity = (x_after - x_before) / self.spec.dt;
        let ctrl_cost = match action {
            ActionRef::F64(a) => control_cost_f64(task.ctrl_cost_weight, a),
            ActionRef::F32(a) => control_cost_f32(task.ctrl_cost_weight, a),
        };
        let (reward, terminated) = match task.health {
            None => (x_velocity - ctrl_cost, false),
            Some(rule) => {
                let healthy = rule.is_healthy(self.data.qpos(), self.data.qvel());
                let healthy_reward = if healthy || task.healthy_reward_always {
                    1.0
                } else {
                    0.0
                };
                ((x_velocity + healthy_reward) - ctrl_cost, !healthy)
            }
        };
        let truncated = self.elapsed >= self.spec.max_episode_steps;
        let outcome = if terminated {
            StepOutcome::Terminated
        } else if truncated {
            StepOutcome::Truncated
        } else {
            StepOutcome::Running
        };
        if outcome.is_done() {
            self.phase = Phase::Ended(outcome);
        }
        Ok(Step {
            observation: self.observation(),
            reward,
            terminated,
            truncated,
            outcome,
        })
    }

    fn check_state(
        &self,
        what: &'static str,
        values: &[f64],
        expected: usize,
    ) -> Result<(), EnvError> {
        if values.len() != expected {
            return Err(EnvError::StateLength {
                what,
                task: self.spec.id.to_string(),
                expected,
                got: values.len(),
            });
        }
        match values.iter().position(|x| !x.is_finite()) {
            Some(index) => Err(EnvError::BadState {
                what,
                index,
                value: values[index],
            }),
            None => Ok(()),
        }
    }
}

impl Env for LocomotionEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) -> Vec<f64> {
        let (qpos, qvel) = noisy_initial_state(
            self.task.task.reset_noise,
            &self.task.init_qpos,
            self.task.task.nv,
            seed,
        );
        self.start_from(&qpos, &qvel)
    }

    fn reset_to_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<Vec<f64>, EnvError> {
        self.check_state("qpos", qpos, self.task.task.nq)?;
        self.check_state("qvel", qvel, self.task.task.nv)?;
        Ok(self.start_from(qpos, qvel))
    }

    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError> {
        self.step_any(ActionRef::F64(action))
    }

    fn step_f32(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        self.step_any(ActionRef::F32(action))
    }

    fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    fn elapsed_steps(&self) -> usize {
        self.elapsed
    }
}
