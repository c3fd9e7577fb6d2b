//! Every decoder on a real exported model (ONNX Runtime, `tt.make_test_model`): the cached,
//! deduplicating model path must give the same plan as TT's way of running the model (a full
//! forward pass over the cropped window for every token, `UncachedModel`), for the same seed;
//! and the closed loop runs on it with the model's own discretizer and metadata.

use decoders::{build_decoder, PlanRng, Planner, PlannerConfig, ValueHeads};
use rand::SeedableRng;
use std::path::{Path, PathBuf};
use tt_model::{Discretizer, OnnxModel, OnnxOptions, SequenceModel, Token, UncachedModel};

/// A small model (K = 3, M = 2, D = 7, V = 10, 2 layers, 2 heads, 32 wide).
fn small_model() -> &'static Path {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        tt_model::testing::RandomTtModel::new(3, 2)
            .vocab(10)
            .size(2, 2, 32)
            .seed(5)
            .make_in(Path::new(env!("CARGO_TARGET_TMPDIR")))
            .expect("tt.make_test_model")
    })
}

fn options() -> OnnxOptions {
    OnnxOptions {
        intra_threads: 1,
        ..OnnxOptions::default()
    }
}

#[test]
fn decoders_plan_identically_on_cached_and_tt_style_models() {
    let dir = small_model();
    let mut cached = OnnxModel::load(dir, options()).unwrap();
    let mut reference = OnnxModel::load(dir, options()).unwrap();
    let meta = cached.metadata().clone();
    let layout = cached.layout();
    let disc = Discretizer::from_metadata(&meta).unwrap();
    let heads = ValueHeads::from_edges(
        disc.edges(layout.reward_index()).unwrap(),
        disc.edges(layout.value_index()).unwrap(),
    );
    // Three context transitions and an observation; a 2-transition window forces crops.
    let d = layout.transition_dim();
    let prefix: Vec<Token> = (0..3 * d + 3)
        .map(|i| ((i * 7 + 3) % 10) as Token)
        .collect();
    let common = "horizon = 3\nmax_context_transitions = 2";
    let configs = [
        ("beam", format!("{common}\nbeam_width = 4\nn_expand = 2")),
        (
            "diverse_beam",
            format!("{common}\nbeam_width = 4\nn_expand = 2\ngroups = 2"),
        ),
        ("sampling", format!("{common}\nsamples = 6")),
        ("pbs", format!("{common}\nbeam_width = 4\nn_expand = 2")),
    ];
    for (name, params) in configs {
        let table: toml::Table = params.parse().unwrap();
        let mut a = build_decoder(name, table.clone()).unwrap();
        let mut b = build_decoder(name, table).unwrap();
        let (pa, da) = a
            .plan(
                &mut cached,
                &heads,
                &prefix,
                &mut PlanRng::seed_from_u64(17),
            )
            .unwrap();
        let mut tt_way = UncachedModel::new(&mut reference);
        let (pb, db) = b
            .plan(
                &mut tt_way as &mut dyn SequenceModel,
                &heads,
                &prefix,
                &mut PlanRng::seed_from_u64(17),
            )
            .unwrap();
        assert_eq!(pa.tokens, pb.tokens, "{name}");
        assert!(
            (pa.value - pb.value).abs() < 1e-4,
            "{name}: {} vs {}",
            pa.value,
            pb.value
        );
        for (x, y) in da.steps.iter().zip(&db.steps) {
            assert_eq!(x.kept, y.kept, "{name}");
        }
        assert_eq!(pa.tokens.len(), 3 * d);
    }
}

#[test]
fn closed_loop_runs_on_an_exported_model() {
    let dir = small_model();
    let mut model = OnnxModel::load(dir, options()).unwrap();
    let meta = model.metadata().clone();
    let disc = Discretizer::from_metadata(&meta).unwrap();
    let table: toml::Table = "horizon = 2\nbeam_width = 4\nmax_context_transitions = 2"
        .parse()
        .unwrap();
    let decoder = build_decoder("pbs", table).unwrap();
    let mut planner = Planner::new(
        decoder,
        &mut model,
        disc,
        PlannerConfig::from_metadata(&meta),
    )
    .unwrap();
    let mut rng = PlanRng::seed_from_u64(0);
    let mut obs = vec![0.1, -0.2, 0.3];
    for step in 0..4 {
        let (action, diag) = planner.act(&obs, &mut rng).unwrap();
        assert_eq!(action.len(), 2);
        assert!(action.iter().all(|a| a.is_finite()));
        assert!(diag.steps.iter().all(|s| s.solve.is_some()), "step {step}");
        planner.observe(&obs, &action, 0.5).unwrap();
        obs = obs.iter().map(|x| x + 0.1).collect();
    }
    assert_eq!(planner.context_len(), 2);
    assert_eq!(planner.last_prefix().len(), 2 * 7 + 3);
}
