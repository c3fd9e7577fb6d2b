//! One episode: reset the environment with the run's seed, plan every step with TT's closed
//! loop, execute the plan's first action, and report each step's time by component.

use std::time::{Duration, Instant};

use decoders::{PlanDiagnostics, PlanRng, Planner, PlannerConfig, Registry};
use experiments::{EpisodeObserver, EpisodeResult, Outcome, Replay, RunError, RunSpec, StepReport};
use locomotion::{d4rl_normalized_score, EnvId, StepOutcome};
use rand::SeedableRng;
use tt_model::Discretizer;

use super::episode_metrics::EpisodeMetrics;
use super::models::LoadedModel;

pub(super) fn play(
    registry: &Registry,
    spec: &RunSpec,
    id: EnvId,
    env: &mut dyn locomotion::Env,
    model: &mut LoadedModel,
    observer: &mut dyn EpisodeObserver,
) -> Result<EpisodeResult, RunError> {
    let meta = model.metadata().clone();
    let model = model.sequence_model();
    let discretizer = Discretizer::from_metadata(&meta)
        .map_err(|e| RunError::new(format!("model {}: {e}", spec.model.display())))?;
    // The params are the registry's resolved table (what the record holds and the id hashes).
    let decoder = registry
        .build(&spec.decoder_kind, &spec.params)
        .map_err(|e| RunError::new(e.to_string()))?;
    let mut planner = Planner::new(
        decoder,
        model,
        discretizer,
        PlannerConfig::from_metadata(&meta),
    )
    .map_err(|e| RunError::new(e.to_string()))?;
    let mut rng = PlanRng::seed_from_u64(spec.seed);
    let mut obs = env.reset(spec.seed);
    let mut replay = Replay {
        qpos: env.qpos().to_vec(),
        qvel: env.qvel().to_vec(),
        actions: Vec::new(),
    };
    let mut diag = EpisodeMetrics::default();
    let (mut raw_return, mut length) = (0.0, 0u64);
    let mut outcome = Outcome::TimeLimit;
    while length < spec.episode_length {
        let start = Instant::now();
        let (action, plan) = planner
            .act(&obs, &mut rng)
            .map_err(|e| RunError::new(format!("step {length}: planning: {e}")))?;
        let planned = start.elapsed();
        let env_start = Instant::now();
        let step = env
            .step(&action)
            .map_err(|e| RunError::new(format!("step {length}: env: {e}")))?;
        let env_time = env_start.elapsed();
        replay.actions.push(action.clone());
        diag.add(planner.decoder(), &plan);
        length += 1;
        // A diverged step's reward is NaN by contract: the return counts the steps before it.
        let reward = if step.outcome == StepOutcome::Diverged {
            0.0
        } else {
            step.reward
        };
        raw_return += reward;
        diag.reward.push(reward);
        if step.outcome == StepOutcome::Running {
            planner
                .observe(&obs, &action, reward)
                .map_err(|e| RunError::new(format!("step {length}: context: {e}")))?;
        }
        observer.on_step(&StepReport {
            reward,
            components: &components(&plan, planned, env_time, start.elapsed()),
        });
        match step.outcome {
            StepOutcome::Running => obs = step.observation,
            StepOutcome::Truncated => break,
            StepOutcome::Terminated => {
                outcome = Outcome::Terminated;
                break;
            }
            StepOutcome::Diverged => {
                tracing::warn!(run = %spec.run_id, step = length, "simulation diverged");
                outcome = Outcome::Diverged;
                break;
            }
        }
    }
    let (diagnostics, series) = diag.finish();
    Ok(EpisodeResult {
        raw_return,
        normalized_return: d4rl_normalized_score(id.family, raw_return),
        length,
        outcome,
        diagnostics,
        series,
        replay: Some(replay),
    })
}

/// The step's wall time split into the decoder's own components, the env, and the rest
/// (planner bookkeeping, diagnostics), so the parts sum to the whole.
fn components(
    plan: &PlanDiagnostics,
    planned: Duration,
    env: Duration,
    total: Duration,
) -> [(&'static str, Duration); 5] {
    let secs = |s: f64| Duration::from_secs_f64(s.max(0.0));
    let t = &plan.timings;
    let model = secs(t.model);
    let scoring = secs(t.scoring);
    let solver = secs(t.solver);
    let inside = (model + scoring + solver).min(planned);
    let other = total.saturating_sub(inside + env);
    [
        ("model", model),
        ("scoring", scoring),
        ("solver", solver),
        ("env", env),
        ("other", other),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use decoders::Timings;

    #[test]
    fn components_sum_to_the_step() {
        // Compared against the step's measured wall time: the parts must add up to it.
        let p = PlanDiagnostics {
            timings: Timings {
                model: 0.5,
                scoring: 0.1,
                solver: 0.2,
                other: 0.05,
                total: 0.9,
            },
            ..PlanDiagnostics::default()
        };
        let total = Duration::from_millis(1200);
        let parts = components(
            &p,
            Duration::from_millis(900),
            Duration::from_millis(100),
            total,
        );
        let sum: Duration = parts.iter().map(|(_, d)| *d).sum();
        assert_eq!(sum, total);
        assert_eq!(parts[0], ("model", Duration::from_millis(500)));
        assert_eq!(parts[4], ("other", Duration::from_millis(300)));
    }
}
