//! Shared helpers of the integration tests: test models made by the Python side
//! (`tt.make_test_model`) and PyTorch reference logits (`tt.reference_logits`).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use ndarray::Array2;
use tt_model::{window_start, OnnxModel, SequenceModel};

/// The repository root (tests run from the crate directory).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .expect("repo root")
}

fn python() -> Command {
    let py = std::env::var("PBS_PYTHON")
        .expect("PBS_PYTHON is set by .cargo/config.toml (scripts/setup.sh)");
    let mut c = Command::new(py);
    c.current_dir(repo_root()).env("PYTHONPATH", "models");
    c
}

/// A small model (K=3, M=2, D=7, V=10, 2 layers, 2 heads, 32 wide), made once and reused while
/// the exporter's sources are unchanged.
pub fn small_model() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        tt_model::testing::RandomTtModel::new(3, 2)
            .vocab(10)
            .size(2, 2, 32)
            .seed(3)
            .make_in(Path::new(env!("CARGO_TARGET_TMPDIR")))
            .expect("tt.make_test_model")
    })
}

/// PyTorch's full-window logits for `windows`: `[window][position][V+1]`.
pub fn reference_logits(model: &Path, windows: &[Vec<u32>]) -> Vec<Vec<Vec<f32>>> {
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let tag = format!("{}-{:?}", std::process::id(), std::thread::current().id());
    let input = tmp
        .join(format!("ref-in-{tag}.json"))
        .to_string_lossy()
        .replace(['(', ')'], "");
    let output = tmp
        .join(format!("ref-out-{tag}.json"))
        .to_string_lossy()
        .replace(['(', ')'], "");
    std::fs::write(
        &input,
        serde_json::json!({ "windows": windows }).to_string(),
    )
    .expect("write windows");
    let out = python()
        .args(["-m", "tt.reference_logits", "--model"])
        .arg(model)
        .args(["--input", &input, "--output", &output])
        .output()
        .expect("run tt.reference_logits");
    assert!(
        out.status.success(),
        "tt.reference_logits failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&output).expect("read logits"))
            .expect("json");
    let _ = std::fs::remove_file(&input);
    let _ = std::fs::remove_file(&output);
    serde_json::from_value(v["logits"].clone()).expect("logits [[[f32]]]")
}

/// A small deterministic generator (SplitMix64), so the tests need no RNG crate.
pub struct Rng(pub u64);

impl Rng {
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// The small model's bins per dimension.
pub const V: u32 = 10;

/// Random tokens of the small model (V = 10): mostly bins, sometimes the stop token.
pub fn random_window(rng: &mut Rng, len: usize) -> Vec<u32> {
    // Mostly bins, sometimes the stop token, to cover its embedding row too.
    (0..len)
        .map(|_| {
            if rng.below(12) == 0 {
                V
            } else {
                rng.below(V as usize) as u32
            }
        })
        .collect()
}

/// Largest absolute difference of two equally long slices.
pub fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The small model's transition width.
pub const D: usize = 7;

/// TT's way, on ONNX Runtime: for every row, the full cropped window, last position.
pub fn uncached(model: &mut OnnxModel, histories: &[Vec<u32>], max_window: usize) -> Array2<f32> {
    let mut out = Array2::zeros((histories.len(), V as usize + 1));
    for (r, h) in histories.iter().enumerate() {
        let w = &h[window_start(h.len(), max_window, D)..];
        let l = model.forward_windows(&[w]).expect("forward");
        out.row_mut(r).assign(&l[0].row(w.len() - 1));
    }
    out
}

/// Steps the small model's `model` through crops (every 7 tokens once the 20-token window is
/// full), reorders with duplicates, and pruning steps (`step_and_reorder`), checking every
/// row's history; returns the largest difference of its logits from TT's uncached cropped
/// forward, run on `reference` ([`uncached`]).
pub fn crop_scenario(model: &mut dyn SequenceModel, reference: &mut OnnxModel, seed: u64) -> f32 {
    let max_window = 3 * D - 1; // 20 tokens: a crop every 7 tokens once the window is full
    let mut rng = Rng(seed);
    let prefix = random_window(&mut rng, 2 * D + 3);
    let mut hist: Vec<Vec<u32>> = vec![prefix.clone(); 4];
    let mut logits = model.begin(&prefix, 4, max_window).expect("begin");
    let mut worst = max_diff(
        logits.as_slice().unwrap(),
        uncached(reference, &hist, max_window).as_slice().unwrap(),
    );
    for step in 0..45 {
        if step % 6 == 5 {
            // Prune and expand with duplicates (the batch size changes too).
            let rows = hist.len();
            let n = 3 + rng.below(4);
            let parents: Vec<usize> = (0..n)
                .map(|i| if i % 3 == 0 { 0 } else { rng.below(rows) })
                .collect();
            model.reorder(&parents).expect("reorder");
            hist = parents.iter().map(|&p| hist[p].clone()).collect();
        }
        // Tokens from a small set so that duplicates keep occurring (exercises deduplication).
        let tokens: Vec<u32> = (0..hist.len()).map(|_| rng.below(3) as u32).collect();
        for (h, &t) in hist.iter_mut().zip(&tokens) {
            h.push(t);
        }
        if step % 4 == 3 {
            // Step then prune in one call: only the kept rows are computed.
            let keep: Vec<usize> = (0..hist.len()).rev().step_by(2).chain([0]).collect();
            logits = model
                .step_and_reorder(&tokens, &keep)
                .expect("step_and_reorder");
            hist = keep.iter().map(|&p| hist[p].clone()).collect();
        } else {
            logits = model.step(&tokens).expect("step");
        }
        let want = uncached(reference, &hist, max_window);
        worst = worst.max(max_diff(
            logits.as_slice().unwrap(),
            want.as_slice().unwrap(),
        ));
        for (r, h) in hist.iter().enumerate() {
            assert_eq!(
                model.history(r),
                &h[..],
                "history of row {r} after step {step}"
            );
        }
    }
    worst
}
