//! The ONNX model against independent references: PyTorch's forward pass (computed by the
//! Python side during the test), and our own uncached full-window forward with TT's cropping.

mod common;

use common::{crop_scenario, max_diff, random_window, reference_logits, small_model, Rng, D};
use tt_model::{OnnxModel, OnnxOptions, RefillStrategy, SequenceModel, Token, UncachedModel};

#[test]
fn onnx_logits_equal_pytorch() {
    // Reference: tt.reference_logits (PyTorch, full window, no cache) on the same windows.
    let dir = small_model();
    let mut model = OnnxModel::load(dir, OnnxOptions::default()).expect("load");
    let mut rng = Rng(11);
    let lengths = [1usize, 5, 7, 8, 20, 33, 69];
    let windows: Vec<Vec<Token>> = lengths
        .iter()
        .map(|&l| random_window(&mut rng, l))
        .collect();
    let reference = reference_logits(dir, &windows);
    let mut worst = 0.0f32;
    for (w, want) in windows.iter().zip(&reference) {
        // Uncached forward pass of the prefill graph.
        let got = &model.forward_windows(&[w.as_slice()]).expect("forward")[0];
        for (p, row) in want.iter().enumerate() {
            worst = worst.max(max_diff(got.row(p).as_slice().unwrap(), row));
        }
        // Cached path: begin on the first token, then one step per token (no crop: the window
        // never exceeds block_size).
        let mut logits = model.begin(&w[..1], 1, 69).expect("begin");
        worst = worst.max(max_diff(logits.row(0).as_slice().unwrap(), &want[0]));
        for (p, &t) in w.iter().enumerate().skip(1) {
            logits = model.step(&[t]).expect("step");
            worst = worst.max(max_diff(logits.row(0).as_slice().unwrap(), &want[p]));
        }
    }
    assert!(worst <= 1e-4, "ONNX vs PyTorch max |diff| = {worst}");
}

/// The small model as format 2 exported it: the same graphs without the extend graph (and
/// without format 4's weights file).
fn format_two_model() -> &'static std::path::Path {
    static DIR: std::sync::OnceLock<std::path::PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dst = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("tt-format2");
        let _ = std::fs::remove_dir_all(&dst);
        std::fs::create_dir_all(&dst).unwrap();
        for f in ["prefill.onnx", "decode.onnx"] {
            std::fs::copy(small_model().join(f), dst.join(f)).unwrap();
        }
        let text = std::fs::read_to_string(small_model().join("model.json")).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v["format_version"] = 2.into();
        v["graphs"].as_object_mut().unwrap().remove("extend");
        v.as_object_mut().unwrap().remove("weights");
        std::fs::write(dst.join("model.json"), v.to_string()).unwrap();
        dst
    })
}

fn run_scenario_on(
    dir: &std::path::Path,
    options: OnnxOptions,
    seed: u64,
) -> (f32, tt_model::ModelTimings) {
    let mut model = OnnxModel::load(dir, options).expect("load");
    let mut reference = OnnxModel::load(small_model(), OnnxOptions::default()).expect("load");
    let worst = crop_scenario(&mut model, &mut reference, seed);
    (worst, model.timings())
}

#[test]
fn cached_decoding_equals_uncached_tt_cropping() {
    // Reference: uncached full-window forward passes with TT's cropping rule, every step, after
    // crops at several boundaries and after reorders with duplicates; every re-fill strategy.
    let strategies = [
        RefillStrategy::Plain,
        RefillStrategy::SharedPrefix,
        RefillStrategy::PrefixTree,
        RefillStrategy::Auto { decode_cost: 2.5 },
        RefillStrategy::AutoSharedPrefix { decode_cost: 2.5 },
    ];
    for (i, refill) in strategies.into_iter().enumerate() {
        for (deduplicate, dir) in [
            (false, small_model()),
            (true, small_model()),
            (true, format_two_model()),
        ] {
            let options = OnnxOptions {
                refill,
                deduplicate,
                ..OnnxOptions::default()
            };
            let (worst, timings) = run_scenario_on(dir, options, 100 + i as u64);
            let refills = timings.refills;
            assert!(
                refills >= 5,
                "the scenario must cross several crop boundaries ({refills})"
            );
            assert!(
                worst <= 1e-5,
                "{refill:?} dedup={deduplicate}: max |diff| {worst}"
            );
        }
    }
}

#[test]
fn the_prefix_tree_computes_each_shared_prefix_once() {
    // The same calls (tokens come from the scenario's own generator, not from the logits) under
    // the shared-prefix and the prefix-tree re-fill: the tree must compute fewer cached rows,
    // since the scenario's windows share prefixes below their common one, and both stay within
    // 1e-5 of TT's full-window forward pass (checked inside the scenario).
    let run = |dir: &std::path::Path, refill| {
        let options = OnnxOptions {
            refill,
            deduplicate: true,
            ..OnnxOptions::default()
        };
        let (worst, timings) = run_scenario_on(dir, options, 7);
        assert!(worst <= 1e-5, "{refill:?}: max |diff| {worst}");
        timings
    };
    let shared = run(small_model(), RefillStrategy::SharedPrefix);
    let tree = run(format_two_model(), RefillStrategy::PrefixTree);
    assert_eq!(shared.refills, tree.refills);
    assert!(
        tree.decode_rows < shared.decode_rows,
        "tree {} rows, shared prefix {}",
        tree.decode_rows,
        shared.decode_rows
    );
    assert_eq!(tree.extend_runs, 0, "format 2 has no extend graph");
    // With the extend graph the tree runs as multi-token passes over stretches of levels:
    // fewer runtime calls, at most the shared prefix's rows (a stretch computes at most one row
    // per window and position), at least the tree's nodes (each at least once).
    let extended = run(small_model(), RefillStrategy::PrefixTree);
    assert!(extended.extend_runs > 0);
    let rows = extended.decode_rows + extended.extend_tokens;
    assert!(
        (tree.decode_rows..=shared.decode_rows).contains(&rows),
        "{rows} rows, tree {}, shared prefix {}",
        tree.decode_rows,
        shared.decode_rows
    );
    assert!(extended.decode_runs + extended.extend_runs < tree.decode_runs);
}

#[test]
fn uncached_model_matches_cached_through_the_trait() {
    // UncachedModel (TT's way, and the trait's default step_and_reorder) against the cached
    // model on the same calls, across crops and duplicate-making reorders.
    let mut cached = OnnxModel::load(small_model(), OnnxOptions::default()).expect("load");
    let mut inner = OnnxModel::load(small_model(), OnnxOptions::default()).expect("load");
    let mut plain = UncachedModel::new(&mut inner);
    let mut rng = Rng(5);
    let prefix = random_window(&mut rng, D + 2);
    let a = cached.begin(&prefix, 3, 2 * D - 1).unwrap();
    let b = plain.begin(&prefix, 3, 2 * D - 1).unwrap();
    let mut worst = max_diff(a.as_slice().unwrap(), b.as_slice().unwrap());
    for step in 0..20 {
        let tokens: Vec<Token> = (0..cached.rows()).map(|_| rng.below(4) as Token).collect();
        let (a, b) = if step % 5 == 4 {
            let keep = [2, 0, 0, 1];
            let keep = &keep[..cached.rows().min(3) + 1];
            let keep: Vec<usize> = keep.iter().map(|&k| k % cached.rows()).collect();
            (
                cached.step_and_reorder(&tokens, &keep).unwrap(),
                plain.step_and_reorder(&tokens, &keep).unwrap(),
            )
        } else {
            (cached.step(&tokens).unwrap(), plain.step(&tokens).unwrap())
        };
        worst = worst.max(max_diff(a.as_slice().unwrap(), b.as_slice().unwrap()));
        assert_eq!(cached.rows(), plain.rows());
        for r in 0..cached.rows() {
            assert_eq!(cached.history(r), plain.history(r));
        }
    }
    assert!(worst <= 1e-5, "max |diff| {worst}");
}
