//! The `Env` trait the runner and the closed-loop planner program against, and what one step
//! returns.

use crate::error::EnvError;
use crate::id::EnvId;

/// How an episode stands after a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StepOutcome {
    /// The episode goes on.
    Running,
    /// The task ended it (the robot fell). Takes precedence over `Truncated` when both happen
    /// on the same step; `Step::truncated` still reports the time limit.
    Terminated,
    /// The time limit was reached.
    Truncated,
    /// The simulation became unstable (MuJoCo flagged a bad position, velocity or acceleration,
    /// or the state is not finite). Observation and reward of this step are NaN so that they
    /// cannot be mistaken for real values.
    Diverged,
}

impl StepOutcome {
    /// Whether the episode is over.
    pub fn is_done(self) -> bool {
        self != StepOutcome::Running
    }
}

/// What one environment step returns: Gymnasium's `(obs, reward, terminated, truncated)` plus
/// the outcome that folds them (and divergence) into one value.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The observation after the step.
    pub observation: Vec<f64>,
    /// The reward of the step.
    pub reward: f64,
    /// Gymnasium's `terminated`.
    pub terminated: bool,
    /// Gymnasium's `truncated` (the time limit).
    pub truncated: bool,
    /// The episode state after the step.
    pub outcome: StepOutcome,
}

/// Shape and limits of an environment, for sizing models and checking datasets against it.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    /// Which environment.
    pub id: EnvId,
    /// Length of an observation.
    pub observation_dim: usize,
    /// Length of an action.
    pub action_dim: usize,
    /// Lower control bound per actuator (MuJoCo clamps controls to it; actions are not clipped).
    pub action_low: Vec<f64>,
    /// Upper control bound per actuator.
    pub action_high: Vec<f64>,
    /// Steps after which an episode is truncated.
    pub max_episode_steps: usize,
    /// Simulated seconds per step (MuJoCo timestep times frame skip).
    pub dt: f64,
}

/// A reinforcement-learning environment with seeded resets. `Send` implementations can run
/// episodes on worker threads.
pub trait Env {
    /// Shape and limits.
    fn spec(&self) -> &EnvSpec;

    /// Starts an episode from the task's initial state plus reset noise drawn from a generator
    /// seeded with `seed`: the same seed gives the same start on every machine.
    fn reset(&mut self, seed: u64) -> Vec<f64>;

    /// Starts an episode from an exact state (e.g. to replay a recorded start, or to compare
    /// against another simulator). Returns the observation.
    fn reset_to_state(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<Vec<f64>, EnvError>;

    /// Applies an action for one step. The action is not clipped (MuJoCo clamps controls to
    /// their range; the control cost uses the action as given).
    fn step(&mut self, action: &[f64]) -> Result<Step, EnvError>;

    /// As `step`, for float32 actions: the control cost is computed in float32 as Gymnasium
    /// computes it for a float32 action, so rewards match it bit for bit.
    fn step_f32(&mut self, action: &[f32]) -> Result<Step, EnvError>;

    /// Generalised positions of the current state.
    fn qpos(&self) -> &[f64];

    /// Generalised velocities of the current state.
    fn qvel(&self) -> &[f64];

    /// Steps taken since the last reset.
    fn elapsed_steps(&self) -> usize;

    /// Which environment.
    fn id(&self) -> EnvId {
        self.spec().id
    }

    /// Length of an observation.
    fn observation_dim(&self) -> usize {
        self.spec().observation_dim
    }

    /// Length of an action.
    fn action_dim(&self) -> usize {
        self.spec().action_dim
    }

    /// Steps after which an episode is truncated.
    fn max_episode_steps(&self) -> usize {
        self.spec().max_episode_steps
    }
}
