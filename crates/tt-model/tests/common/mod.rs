//! Shared helpers of the integration tests: test models made by the Python side
//! (`tt.make_test_model`) and PyTorch reference logits (`tt.reference_logits`).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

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
