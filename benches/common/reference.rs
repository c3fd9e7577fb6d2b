//! TT's own planner as the speed reference: `python -m tt.tt_planner` (models/tt/tt_planner.py,
//! TT's `beam_plan` in PyTorch with a full-window forward pass per sampled token) on the same
//! model directory, prefix, settings and thread count as a Rust measurement.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The `beam_plan` settings passed to `tt.tt_planner` (TT's names).
#[derive(Debug, Clone)]
pub struct ReferenceSettings {
    /// Planning horizon in transitions.
    pub horizon: usize,
    /// Beams kept after each step.
    pub beam_width: usize,
    /// Copies of each beam before the actions are sampled.
    pub n_expand: usize,
    /// `max_context_transitions`: windows are cropped to `context * D - 1` tokens.
    pub context: usize,
    /// TT's cdf filter on action tokens (`None`: off).
    pub cdf_act: Option<f64>,
    /// `torch.set_num_threads`.
    pub threads: usize,
    /// Timed planning steps after one warm-up.
    pub reps: usize,
}

/// Why the reference could not be measured.
#[derive(Debug)]
pub enum ReferenceError {
    /// `PBS_PYTHON` is not set.
    NoPython,
    /// Writing the prefix, starting Python or reading its output failed.
    Io(PathBuf, std::io::Error),
    /// `tt.tt_planner` exited with an error.
    Failed { command: String, stderr: String },
    /// Its JSON output has no `median`.
    BadOutput(PathBuf, String),
}

impl std::fmt::Display for ReferenceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NoPython => write!(
                f,
                "PBS_PYTHON is not set: run scripts/setup.sh (it writes .cargo/config.toml)"
            ),
            Self::Io(path, e) => write!(f, "{}: {e}", path.display()),
            Self::Failed { command, stderr } => write!(f, "{command} failed: {stderr}"),
            Self::BadOutput(path, why) => write!(f, "{}: {why}", path.display()),
        }
    }
}

impl std::error::Error for ReferenceError {}

/// Median seconds per planning step of TT's planner on `model_dir` from `prefix` (raw tokens
/// ending in a whole observation). Runs `$PBS_PYTHON -m tt.tt_planner` from the repository root.
pub fn tt_reference_median(
    model_dir: &Path,
    prefix: &[u32],
    s: &ReferenceSettings,
) -> Result<f64, ReferenceError> {
    let python = std::env::var_os("PBS_PYTHON").ok_or(ReferenceError::NoPython)?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scratch = std::env::temp_dir();
    let tag = std::process::id();
    let prefix_path = scratch.join(format!("pbs-reference-prefix-{tag}.json"));
    let out_path = scratch.join(format!("pbs-reference-timing-{tag}.json"));
    let prefix_json = serde_json::json!({ "prefix": prefix }).to_string();
    std::fs::write(&prefix_path, prefix_json)
        .map_err(|e| ReferenceError::Io(prefix_path.clone(), e))?;
    let args = planner_args(model_dir, s, &prefix_path, &out_path);
    let output = Command::new(&python)
        .current_dir(root)
        .env("PYTHONPATH", "models")
        .args(&args)
        .output()
        .map_err(|e| ReferenceError::Io(PathBuf::from(&python), e));
    let _ = std::fs::remove_file(&prefix_path);
    let output = output?;
    if !output.status.success() {
        return Err(ReferenceError::Failed {
            command: format!("{} {}", python.to_string_lossy(), args.join(" ")),
            stderr: String::from_utf8_lossy(&output.stderr).into_owned(),
        });
    }
    let text =
        std::fs::read_to_string(&out_path).map_err(|e| ReferenceError::Io(out_path.clone(), e))?;
    let _ = std::fs::remove_file(&out_path);
    let json: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| ReferenceError::BadOutput(out_path.clone(), e.to_string()))?;
    json["median"]
        .as_f64()
        .ok_or_else(|| ReferenceError::BadOutput(out_path, "no number \"median\"".into()))
}

fn planner_args(model_dir: &Path, s: &ReferenceSettings, prefix: &Path, out: &Path) -> Vec<String> {
    let cdf = s.cdf_act.map_or("none".to_string(), |c| c.to_string());
    [
        "-m",
        "tt.tt_planner",
        "--model",
        &model_dir.to_string_lossy(),
        "--horizon",
        &s.horizon.to_string(),
        "--beam-width",
        &s.beam_width.to_string(),
        "--n-expand",
        &s.n_expand.to_string(),
        "--context",
        &s.context.to_string(),
        "--cdf-act",
        &cdf,
        "--threads",
        &s.threads.to_string(),
        "--reps",
        &s.reps.to_string(),
        "--prefix-json",
        &prefix.to_string_lossy(),
        "--json",
        &out.to_string_lossy(),
    ]
    .iter()
    .map(|a| a.to_string())
    .collect()
}
