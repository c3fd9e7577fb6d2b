//! Planning steps on a shipped model at one of TT's search settings, in the steady state: the
//! prefixes a real closed-loop episode (MuJoCo environment, beam search) meets once its context
//! is full, replayed for every variant, so that all variants plan from the same inputs.

use decoders::{build_decoder, PlanRng, Planner, PlannerConfig, ValueHeads};
use locomotion::{assets_dir_from_env, make_env, EnvId, StepOutcome};
use rand::SeedableRng;
use std::path::Path;
use std::time::Instant;
use tt_model::{
    Discretizer, ModelMetadata, ModelTimings, NativeModel, OnnxModel, SequenceModel, Token,
};

/// The decoder parameters of TT's search for a dataset (horizon, beam width; n_expand 2,
/// context 5, cdf_act 0.6 are TT's locomotion defaults and this project's).
pub fn search_table(horizon: usize, beam_width: usize) -> toml::Table {
    format!("horizon = {horizon}\nbeam_width = {beam_width}\nn_expand = 2")
        .parse()
        .expect("a valid table")
}

/// A model the benches time: its metadata, and counters that can be zeroed.
pub trait Timed: SequenceModel {
    /// The model's `model.json`.
    fn meta(&self) -> &ModelMetadata;
    /// Zeroes the counters of [`SequenceModel::timings`].
    fn reset(&mut self);
}

impl Timed for OnnxModel {
    fn meta(&self) -> &ModelMetadata {
        self.metadata()
    }
    fn reset(&mut self) {
        self.reset_timings()
    }
}

impl Timed for NativeModel {
    fn meta(&self) -> &ModelMetadata {
        self.metadata()
    }
    fn reset(&mut self) {
        self.reset_timings()
    }
}

/// The value heads of `model` (its bin edges and calibration temperatures).
pub fn heads(model: &impl Timed) -> ValueHeads {
    let meta = model.meta();
    let layout = meta.layout();
    let disc = Discretizer::from_metadata(meta).expect("the model's discretizer");
    ValueHeads::from_edges(
        disc.edges(layout.reward_index()).unwrap(),
        disc.edges(layout.value_index()).unwrap(),
    )
    .with_temperatures(meta.temperature.reward, meta.temperature.value)
    .unwrap()
}

/// Plays `steps` planning steps of a beam-search episode from reset seed 0 and returns the
/// prefixes of the steps whose context is full (5 transitions: steps 5 and later).
pub fn steady_prefixes(
    model: &mut OnnxModel,
    env: &str,
    search: &toml::Table,
    steps: usize,
) -> Vec<Vec<Token>> {
    let id: EnvId = env.parse().expect("an env id");
    let mut env = make_env(id, assets_dir_from_env().expect("PBS_GYM_ASSETS")).expect("env");
    let meta = model.metadata().clone();
    let disc = Discretizer::from_metadata(&meta).unwrap();
    let decoder = build_decoder("beam", search.clone()).unwrap();
    let mut planner =
        Planner::new(decoder, model, disc, PlannerConfig::from_metadata(&meta)).unwrap();
    let mut rng = PlanRng::seed_from_u64(0);
    let mut obs = env.reset(0);
    let mut out = Vec::new();
    for _ in 0..steps {
        let (action, _) = planner.act(&obs, &mut rng).expect("plan");
        if planner.context_len() >= 5 {
            out.push(planner.last_prefix().to_vec());
        }
        let step = env.step(&action).expect("env step");
        if step.outcome != StepOutcome::Running {
            break;
        }
        planner.observe(&obs, &action, step.reward).unwrap();
        obs = step.observation;
    }
    out
}

/// Median seconds per planning step of `decoder` over `prefixes` (one plan each, seeded by its
/// index), and the model's counters summed over them.
pub fn time_plans<M: Timed>(
    model: &mut M,
    decoder: &str,
    search: &toml::Table,
    prefixes: &[Vec<Token>],
) -> (f64, ModelTimings, usize) {
    let heads = heads(model);
    let mut d = build_decoder(decoder, search.clone()).unwrap();
    model.reset();
    let mut times = Vec::new();
    for (i, prefix) in prefixes.iter().enumerate() {
        let mut rng = PlanRng::seed_from_u64(i as u64);
        let t0 = Instant::now();
        d.plan(model as &mut dyn SequenceModel, &heads, prefix, &mut rng)
            .expect("plan");
        times.push(t0.elapsed().as_secs_f64());
    }
    let timings = SequenceModel::timings(model);
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], timings, prefixes.len())
}

/// The shipped model directory `name` under models/.
pub fn model_dir(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(name)
}
