//! One episode: reset the environment with the run's seed, plan every step with TT's closed
//! loop, execute the plan's first action, and report each step's time by component.

use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use decoders::{PlanDiagnostics, PlanRng, Planner, PlannerConfig, Registry};
use experiments::{
    Diagnostics, EpisodeObserver, EpisodeResult, EpisodeRunner, Outcome, RunError, RunSpec,
    StepReport,
};
use locomotion::{d4rl_normalized_score, EnvFactory, EnvId, StepOutcome};
use rand::SeedableRng;
use tt_model::{Discretizer, OnnxOptions};

use super::models::ModelPool;

/// Plays episodes of any registered env with any exported model and any decoder of its
/// [`Registry`]. Shared by all worker threads: MuJoCo models and ONNX sessions are loaded once
/// and reused, each episode gets its own simulation state, decoder and generator.
#[derive(Debug)]
pub struct TaskRunner<'a> {
    registry: &'a Registry,
    assets: std::path::PathBuf,
    envs: Mutex<HashMap<EnvId, EnvFactory>>,
    models: ModelPool,
    intra_threads: usize,
}

impl<'a> TaskRunner<'a> {
    /// A runner building decoders with `registry`, reading MuJoCo assets from `assets`, whose
    /// ONNX sessions use `intra_threads` threads each (1 when several episodes run at once, so
    /// they do not oversubscribe).
    pub fn new(registry: &'a Registry, assets: std::path::PathBuf, intra_threads: usize) -> Self {
        TaskRunner {
            registry,
            assets,
            envs: Mutex::new(HashMap::new()),
            models: ModelPool::new(OnnxOptions {
                intra_threads: intra_threads.max(1),
                ..OnnxOptions::default()
            }),
            intra_threads: intra_threads.max(1),
        }
    }

    fn factory(&self, id: EnvId) -> Result<EnvFactory, RunError> {
        let mut envs = self
            .envs
            .lock()
            .map_err(|_| RunError::new("env factory lock poisoned by a panicked episode"))?;
        if let Some(f) = envs.get(&id) {
            return Ok(f.clone());
        }
        let f = EnvFactory::new(id, &self.assets)
            .map_err(|e| RunError::new(format!("loading {id}: {e}")))?;
        envs.insert(id, f.clone());
        Ok(f)
    }
}

/// Per-episode accumulation of the decoder's diagnostics.
#[derive(Default)]
struct EpisodeDiagnostics {
    effective_beam_width: Vec<f64>,
    portfolio_size: Vec<f64>,
    portfolio_mu: Vec<f64>,
    portfolio_sigma: Vec<f64>,
    portfolio_mu_spread: Vec<f64>,
    portfolio_variance_spread: Vec<f64>,
    portfolio_mu_shortfall: Vec<f64>,
    portfolio_mu_sigma_corr: Vec<f64>,
    /// The episode step of each `portfolio_mu_sigma_corr` entry (a plan whose correlation is
    /// undefined on every portfolio step has none, so that series can be shorter than `reward`).
    portfolio_mu_sigma_corr_step: Vec<f64>,
    predicted_return: Vec<f64>,
    best_predicted_return: Vec<f64>,
    reward: Vec<f64>,
    solver_failures: u64,
}

impl EpisodeDiagnostics {
    /// Records one plan: its effective beam width (distinct kept sequences, averaged over the
    /// planning steps), PBS's portfolio effective size `1 / sum w^2`, solver failures, and the
    /// return the model predicted for the executed plan.
    fn add(&mut self, plan: &PlanDiagnostics) {
        let steps = &plan.steps;
        if !steps.is_empty() {
            let sum: usize = steps.iter().map(|s| s.effective_beam_width).sum();
            self.effective_beam_width
                .push(sum as f64 / steps.len() as f64);
        }
        let sizes: Vec<f64> = steps
            .iter()
            .filter_map(|s| s.portfolio.as_ref())
            .map(|p| 1.0 / p.weights.iter().map(|w| w * w).sum::<f64>())
            .filter(|x| x.is_finite())
            .collect();
        if !sizes.is_empty() {
            self.portfolio_size
                .push(sizes.iter().sum::<f64>() / sizes.len() as f64);
        }
        // The scale of PBS's problem: mean candidate mu and sigma over the plan's steps.
        let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len().max(1) as f64;
        let portfolios: Vec<_> = steps.iter().filter_map(|s| s.portfolio.as_ref()).collect();
        if !portfolios.is_empty() {
            let mu: Vec<f64> = portfolios.iter().map(|p| mean(&p.mu)).collect();
            let sigma: Vec<f64> = portfolios.iter().map(|p| mean(&p.sigma)).collect();
            self.portfolio_mu.push(mean(&mu));
            self.portfolio_sigma.push(mean(&sigma));
            self.add_spreads(&portfolios);
        }
        self.solver_failures += plan.solver_events().count() as u64;
        // The model's discounted return estimate of the plan that was executed.
        let chosen = steps.last().and_then(|last| {
            let c = *last.kept.get(plan.chosen_beam)?;
            last.returns.get(c).copied()
        });
        // (JSON has no NaN: a decoder that reports no step leaves the series shorter.)
        if let Some(r) = chosen {
            self.predicted_return.push(r);
        }
        // The best estimate among the final beams: the gap to the executed one is what the
        // decoder's `select` rule gave up (zero for TT's rule).
        let best = steps.last().and_then(|last| {
            last.kept
                .iter()
                .filter_map(|&c| last.returns.get(c).copied())
                .reduce(f64::max)
        });
        if let Some(r) = best {
            self.best_predicted_return.push(r);
        }
    }

    /// What drives PBS's weights, averaged over the plan's portfolio steps. Only differences
    /// between candidates matter on the simplex (adding a constant to every mu leaves the
    /// solution unchanged), so the spreads (population std across candidates) of mu and of
    /// sigma^2, not their levels, say whether the return or the risk term decides; the
    /// shortfall `max mu - w'mu` is the predicted return the portfolio gives up for less risk.
    fn add_spreads(&mut self, portfolios: &[&decoders::PortfolioStep]) {
        let with_mu: Vec<_> = portfolios.iter().filter(|p| !p.mu.is_empty()).collect();
        if with_mu.is_empty() {
            return;
        }
        let mean = |xs: &[f64]| xs.iter().sum::<f64>() / xs.len() as f64;
        let spread = |xs: &[f64]| {
            let m = mean(xs);
            (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt()
        };
        let per_step = |f: &dyn Fn(&decoders::PortfolioStep) -> f64| {
            mean(&with_mu.iter().map(|p| f(p)).collect::<Vec<_>>())
        };
        self.portfolio_mu_spread.push(per_step(&|p| spread(&p.mu)));
        self.portfolio_variance_spread.push(per_step(&|p| {
            spread(&p.sigma.iter().map(|s| s * s).collect::<Vec<_>>())
        }));
        self.portfolio_mu_shortfall.push(per_step(&|p| {
            let best = p.mu.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let held: f64 = p.weights.iter().zip(&p.mu).map(|(w, m)| w * m).sum();
            best - held
        }));
        // Pearson correlation of mu and sigma across candidates: when the model is surest of
        // its worst plans (corr near 1), any risk aversion moves weight to them.
        let corrs: Vec<f64> = with_mu
            .iter()
            .map(|p| experiments::stats::pearson(&p.mu, &p.sigma))
            .filter(|c| c.is_finite())
            .collect();
        if !corrs.is_empty() {
            self.portfolio_mu_sigma_corr.push(mean(&corrs));
            // `add` runs before the step's reward is pushed: its length is this step's index.
            self.portfolio_mu_sigma_corr_step
                .push(self.reward.len() as f64);
        }
    }

    fn finish(self) -> (Diagnostics, BTreeMap<String, Vec<f64>>) {
        let mean = |xs: &[f64]| (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64);
        let mut extra = BTreeMap::new();
        if let Some(m) = mean(&self.portfolio_size) {
            extra.insert("mean_portfolio_effective_size".to_string(), m);
        }
        if let Some(m) = mean(&self.portfolio_mu) {
            extra.insert("mean_portfolio_mu".to_string(), m);
        }
        for (name, xs) in [
            ("mean_portfolio_sigma", &self.portfolio_sigma),
            ("mean_portfolio_mu_spread", &self.portfolio_mu_spread),
            (
                "mean_portfolio_variance_spread",
                &self.portfolio_variance_spread,
            ),
            ("mean_portfolio_mu_shortfall", &self.portfolio_mu_shortfall),
            (
                "mean_portfolio_mu_sigma_corr",
                &self.portfolio_mu_sigma_corr,
            ),
        ] {
            if let Some(m) = mean(xs) {
                extra.insert(name.to_string(), m);
            }
        }
        let diagnostics = Diagnostics {
            mean_effective_beam_width: mean(&self.effective_beam_width),
            solver_failures: self.solver_failures,
            extra,
        };
        let mut series = BTreeMap::new();
        series.insert(
            "effective_beam_width".to_string(),
            self.effective_beam_width,
        );
        if !self.portfolio_size.is_empty() {
            series.insert("portfolio_effective_size".to_string(), self.portfolio_size);
        }
        for (name, xs) in [
            ("portfolio_mu_spread", self.portfolio_mu_spread),
            ("portfolio_variance_spread", self.portfolio_variance_spread),
            ("portfolio_mu_shortfall", self.portfolio_mu_shortfall),
            ("portfolio_mu_sigma_corr", self.portfolio_mu_sigma_corr),
            (
                "portfolio_mu_sigma_corr_step",
                self.portfolio_mu_sigma_corr_step,
            ),
        ] {
            if !xs.is_empty() {
                series.insert(name.to_string(), xs);
            }
        }
        series.insert("predicted_return".to_string(), self.predicted_return);
        series.insert(
            "best_predicted_return".to_string(),
            self.best_predicted_return,
        );
        series.insert("reward".to_string(), self.reward);
        (diagnostics, series)
    }
}

impl EpisodeRunner for TaskRunner<'_> {
    fn run_episode(
        &self,
        spec: &RunSpec,
        observer: &mut dyn EpisodeObserver,
    ) -> Result<EpisodeResult, RunError> {
        let id: EnvId = spec
            .env
            .parse()
            .map_err(|e| RunError::new(format!("env {:?}: {e}", spec.env)))?;
        // The config's episode length is the time limit (Gymnasium's `max_episode_steps`).
        let steps = usize::try_from(spec.episode_length).map_err(|_| {
            RunError::new(format!("episode_length {} too large", spec.episode_length))
        })?;
        let mut env = self
            .factory(id)?
            .with_max_episode_steps(steps)
            .map_err(|e| RunError::new(format!("{id}: {e}")))?
            .make();
        let mut model = self
            .models
            .take(&spec.model, &spec.model_hash)
            .map_err(RunError::new)?;
        let result = play(self.registry, spec, id, &mut *env, &mut model, observer);
        self.models.give_back(model);
        result
    }

    fn versions(&self) -> BTreeMap<String, String> {
        let mut v = BTreeMap::new();
        v.insert("pbs".into(), env!("CARGO_PKG_VERSION").into());
        // HEAD (and whether tracked files differed) when the binary's build script last ran.
        v.insert("pbs_build".into(), env!("PBS_BUILD_COMMIT").into());
        v.insert("mujoco".into(), mujoco_rs::mujoco_version().to_string());
        v.insert("onnxruntime".into(), onnxruntime_version());
        // Float reductions may group differently with another thread count, so a rerun that
        // must match a record bit for bit uses the same count (`pbs run --intra-threads`).
        v.insert(
            "onnxruntime_intra_threads".into(),
            self.intra_threads.to_string(),
        );
        // How cache re-fills ran: the paths agree only to float rounding. With a format 3 model
        // (its hash is in the record) the prefix tree's unbranched stretches run as extend passes.
        let options = self.models.options();
        let extend = if options.extend { "on" } else { "off" };
        v.insert(
            "refill".into(),
            format!("{} extend={extend}", options.refill),
        );
        v
    }
}

/// The release the loaded ONNX Runtime library reports itself (`GetVersionString`), with the
/// commit of its build string as earlier records have it (`1.31.1 (6af1a93)`); `unknown` (with
/// a warning) when the library cannot be loaded or asked.
fn onnxruntime_version() -> String {
    let release = match tt_model::runtime_version() {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!(error = %e, "ONNX Runtime version unknown");
            return experiments::provenance::UNKNOWN.to_string();
        }
    };
    let commit = ort::info()
        .split([',', ' '])
        .find_map(|part| part.strip_prefix("git-commit-id="));
    match commit {
        Some(c) => format!("{release} ({c})"),
        None => release,
    }
}

fn play(
    registry: &Registry,
    spec: &RunSpec,
    id: EnvId,
    env: &mut dyn locomotion::Env,
    model: &mut tt_model::OnnxModel,
    observer: &mut dyn EpisodeObserver,
) -> Result<EpisodeResult, RunError> {
    let meta = model.metadata().clone();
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
    let mut diag = EpisodeDiagnostics::default();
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
        diag.add(&plan);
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
    use decoders::{PortfolioStep, StepDiagnostics, Timings};

    fn plan(widths: &[usize], weights: Option<Vec<f64>>) -> PlanDiagnostics {
        PlanDiagnostics {
            steps: widths
                .iter()
                .map(|&w| StepDiagnostics {
                    effective_beam_width: w,
                    portfolio: weights.clone().map(|weights| PortfolioStep {
                        weights,
                        ..PortfolioStep::default()
                    }),
                    ..StepDiagnostics::default()
                })
                .collect(),
            timings: Timings {
                model: 0.5,
                scoring: 0.1,
                solver: 0.2,
                other: 0.05,
                total: 0.9,
            },
            ..PlanDiagnostics::default()
        }
    }

    #[test]
    fn components_sum_to_the_step() {
        // Compared against the step's measured wall time: the parts must add up to it.
        let p = plan(&[1], None);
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

    #[test]
    fn diagnostics_average_over_planning_steps() {
        // Hand-computed: widths (4 + 2) / 2 = 3; weights (0.5, 0.5) give 1 / 0.5 = 2.
        let mut d = EpisodeDiagnostics::default();
        d.add(&plan(&[4, 2], Some(vec![0.5, 0.5])));
        d.add(&plan(&[1, 1], Some(vec![1.0, 0.0])));
        let (diag, series) = d.finish();
        assert_eq!(series["effective_beam_width"], vec![3.0, 1.0]);
        assert_eq!(series["portfolio_effective_size"], vec![2.0, 1.0]);
        assert_eq!(diag.mean_effective_beam_width, Some(2.0));
        assert_eq!(diag.extra["mean_portfolio_effective_size"], 1.5);
        assert_eq!(diag.solver_failures, 0);
    }
    #[test]
    fn portfolio_spreads_and_shortfall() {
        // Hand-computed: mu (1, 3), sigma (1, 2) -> mu std 1, sigma^2 (1, 4) std 1.5;
        // weights (0.5, 0.5) hold 2 of the best 3: shortfall 1. Final returns (1, 3) with
        // the first beam executed: predicted 1, best 3.
        let mut p = plan(&[2], Some(vec![0.5, 0.5]));
        let step = &mut p.steps[0];
        let portfolio = step.portfolio.as_mut().unwrap();
        portfolio.mu = vec![1.0, 3.0];
        portfolio.sigma = vec![1.0, 2.0];
        step.returns = vec![1.0, 3.0];
        step.kept = vec![0, 1];
        p.chosen_beam = 0;
        let mut d = EpisodeDiagnostics::default();
        d.add(&p);
        let (diag, series) = d.finish();
        assert_eq!(series["portfolio_mu_spread"], vec![1.0]);
        assert_eq!(series["portfolio_variance_spread"], vec![1.5]);
        assert_eq!(series["portfolio_mu_shortfall"], vec![1.0]);
        // Two points always lie on a line: mu rises with sigma, correlation 1.
        assert!((series["portfolio_mu_sigma_corr"][0] - 1.0).abs() < 1e-12);
        assert_eq!(series["portfolio_mu_sigma_corr_step"], vec![0.0]);
        assert_eq!(series["predicted_return"], vec![1.0]);
        assert_eq!(series["best_predicted_return"], vec![3.0]);
        assert_eq!(diag.extra["mean_portfolio_variance_spread"], 1.5);
    }

    #[test]
    fn correlation_entries_carry_their_episode_step() {
        // Step 1's candidates all predict the same mu: the correlation is undefined there and
        // skipped, so the step series says which steps the two entries belong to.
        let with = |mu: [f64; 2]| {
            let mut p = plan(&[2], Some(vec![0.5, 0.5]));
            let portfolio = p.steps[0].portfolio.as_mut().unwrap();
            portfolio.mu = mu.to_vec();
            portfolio.sigma = vec![1.0, 2.0];
            p
        };
        let mut d = EpisodeDiagnostics::default();
        for mu in [[1.0, 3.0], [2.0, 2.0], [3.0, 1.0]] {
            d.add(&with(mu));
            d.reward.push(0.0);
        }
        let (_, series) = d.finish();
        assert_eq!(series["portfolio_mu_sigma_corr"].len(), 2);
        assert!((series["portfolio_mu_sigma_corr"][1] + 1.0).abs() < 1e-12);
        assert_eq!(series["portfolio_mu_sigma_corr_step"], vec![0.0, 2.0]);
        assert_eq!(series["portfolio_mu_spread"].len(), 3);
    }
}
