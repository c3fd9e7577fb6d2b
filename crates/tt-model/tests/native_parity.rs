//! The native model against independent references: PyTorch's forward pass of TT's model code
//! (`tt.reference_logits`, computed by the Python side during the test), and TT's full-window
//! forward pass with TT's cropping, run by ONNX Runtime on the exported prefill graph (itself
//! checked against PyTorch at export), after crops, reorders, duplicates and pruning steps.

mod common;

use common::{crop_scenario, max_diff, random_window, reference_logits, small_model, Rng, D, V};
use tt_model::{
    ModelError, NativeModel, NativeOptions, OnnxModel, OnnxOptions, SequenceModel, Token,
};

#[test]
fn native_logits_equal_pytorch() {
    let dir = small_model();
    let mut model = NativeModel::load(dir, NativeOptions::default()).expect("load");
    let mut rng = Rng(11);
    let windows: Vec<Vec<Token>> = [1usize, 5, 7, 8, 20, 33, 69]
        .iter()
        .map(|&l| random_window(&mut rng, l))
        .collect();
    let reference = reference_logits(dir, &windows);
    let mut worst = 0.0f32;
    for (w, want) in windows.iter().zip(&reference) {
        // The whole window as one re-fill, then one step per token from its first token.
        let whole = model.begin(w, 1, 69).expect("begin");
        worst = worst.max(max_diff(
            whole.row(0).as_slice().unwrap(),
            &want[w.len() - 1],
        ));
        let mut logits = model.begin(&w[..1], 2, 69).expect("begin");
        worst = worst.max(max_diff(logits.row(1).as_slice().unwrap(), &want[0]));
        for (p, &t) in w.iter().enumerate().skip(1) {
            logits = model.step(&[t, t]).expect("step");
            worst = worst.max(max_diff(logits.row(1).as_slice().unwrap(), &want[p]));
        }
    }
    eprintln!("native vs PyTorch: max |diff| {worst:.3e}");
    assert!(worst <= 1e-5, "native vs PyTorch max |diff| = {worst}");
}

/// The crop scenario on the native model, against TT's uncached cropped forward.
fn scenario(options: NativeOptions, seed: u64) -> f32 {
    let mut model = NativeModel::load(small_model(), options).expect("load");
    let mut reference = OnnxModel::load(small_model(), OnnxOptions::default()).expect("load");
    crop_scenario(&mut model, &mut reference, seed)
}

#[test]
fn native_decoding_equals_uncached_tt_cropping() {
    for dedup in [true, false] {
        for seed in [1, 2, 3] {
            let options = NativeOptions {
                deduplicate: dedup,
                ..NativeOptions::default()
            };
            let worst = scenario(options, seed);
            eprintln!("dedup {dedup}, seed {seed}: max |diff| {worst:.3e}");
            assert!(
                worst <= 1e-5,
                "dedup {dedup}, seed {seed}: max |diff| = {worst}"
            );
        }
    }
}

#[test]
fn native_model_hash_is_the_onnx_models() {
    let native = NativeModel::load(small_model(), NativeOptions::default()).expect("load");
    let onnx = OnnxModel::load(small_model(), OnnxOptions::default()).expect("load");
    assert_eq!(native.model_hash(), onnx.model_hash());
}

#[test]
fn a_model_without_weights_is_refused_with_the_reason() {
    let dst = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("tt-format3-native");
    let _ = std::fs::remove_dir_all(&dst);
    std::fs::create_dir_all(&dst).unwrap();
    for f in ["prefill.onnx", "decode.onnx", "extend.onnx"] {
        std::fs::copy(small_model().join(f), dst.join(f)).unwrap();
    }
    let text = std::fs::read_to_string(small_model().join("model.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["format_version"] = 3.into();
    v.as_object_mut().unwrap().remove("weights");
    std::fs::write(dst.join("model.json"), v.to_string()).unwrap();
    match NativeModel::load(&dst, NativeOptions::default()) {
        Err(ModelError::Load { path, reason }) => {
            assert!(path.ends_with("model.json"), "{path}");
            assert!(reason.contains("no weights file"), "{reason}");
        }
        other => panic!("expected a load error, got {other:?}"),
    }
    // ONNX Runtime still runs it.
    OnnxModel::load(&dst, OnnxOptions::default()).expect("format 3 loads with ONNX Runtime");
}

/// Every step's logits of a 48-row search (crops, reorders with duplicates) at `threads`.
fn logits_at(threads: usize, seed: u64) -> Vec<Vec<f32>> {
    logits_with(
        NativeOptions {
            threads,
            deduplicate: false,
            ..NativeOptions::default()
        },
        seed,
    )
}

/// [`logits_at`] with any options.
fn logits_with(options: NativeOptions, seed: u64) -> Vec<Vec<f32>> {
    let mut model = NativeModel::load(small_model(), options).expect("load");
    let mut rng = Rng(seed);
    let prefix = random_window(&mut rng, 2 * D + 3);
    let mut out = vec![
        model
            .begin(&prefix, 48, 3 * D - 1)
            .expect("begin")
            .into_raw_vec_and_offset()
            .0,
    ];
    for step in 0..20 {
        if step % 5 == 4 {
            let parents: Vec<usize> = (0..48).map(|_| rng.below(48)).collect();
            model.reorder(&parents).expect("reorder");
        }
        let tokens: Vec<Token> = (0..48).map(|_| rng.below(V as usize) as Token).collect();
        out.push(
            model
                .step(&tokens)
                .expect("step")
                .into_raw_vec_and_offset()
                .0,
        );
    }
    out
}

/// The first logit at which two searches' logits differ in bits: (step, index, a, b).
fn first_difference(a: &[Vec<f32>], b: &[Vec<f32>]) -> Option<(usize, usize, f32, f32)> {
    a.iter().zip(b).enumerate().find_map(|(step, (x, y))| {
        x.iter()
            .zip(y)
            .position(|(p, q)| p.to_bits() != q.to_bits())
            .map(|i| (step, i, x[i], y[i]))
    })
}

#[test]
fn native_logits_do_not_depend_on_the_cpu() {
    // Reference: the same search with the kernels' plain code (what runs on a CPU without
    // AVX2 and FMA: the software mul_add in the same order). Bit for bit, so that a run's
    // records do not depend on which CPU made them; the first differing value is named.
    let options = |plain_kernels| NativeOptions {
        threads: 1,
        deduplicate: false,
        plain_kernels,
        ..NativeOptions::default()
    };
    let wide = logits_with(options(false), 6);
    let plain = logits_with(options(true), 6);
    if let Some((step, i, a, b)) = first_difference(&wide, &plain) {
        panic!("step {step}, logit {i} is {b} with the plain kernels against {a}");
    }
}

#[test]
fn native_logits_do_not_depend_on_the_thread_count() {
    // Reference: the same search on one thread. Bit for bit, so that a run's records depend
    // on its config only; the first differing value is named.
    let one = logits_at(1, 5);
    for threads in [2, 3] {
        let many = logits_at(threads, 5);
        for (step, (a, b)) in one.iter().zip(&many).enumerate() {
            if let Some(i) = a
                .iter()
                .zip(b)
                .position(|(x, y)| x.to_bits() != y.to_bits())
            {
                panic!(
                    "{threads} threads: step {step}, logit {i} is {} against {} on one thread",
                    b[i], a[i]
                );
            }
        }
    }
}
