//! The floor of a planning step: the FLOPs of the rows it computes at the machine's fp32
//! matrix-product rate, plus the cache bytes its cached passes read at the copy bandwidth.
//! Rates come from `tt.roofline`, measured in the same run with the same thread count.

use std::path::Path;
use std::process::Command;
use tt_model::{ModelMetadata, ModelTimings};

/// Matrix-product rates (GFLOP/s) at a cached step's row count and a forward pass's, and the
/// copy bandwidth (GB/s).
#[derive(Debug, Clone)]
pub struct Rates {
    /// Per shape (`E,E`, `E,4E`, `4E,E`, `E,V+1`) at a beam batch's row count.
    pub step: [f64; 4],
    /// The same at a batch of windows' row count.
    pub pass: [f64; 4],
    /// Copy bandwidth.
    pub copy_gb_s: f64,
}

const SHAPES: [&str; 4] = ["E,E", "E,4E", "4E,E", "E,V+1"];

/// Measures the rates with `tt.roofline` for `meta`'s width and vocabulary.
pub fn measure(meta: &ModelMetadata, threads: usize) -> Result<Rates, String> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let py = std::env::var("PBS_PYTHON").map_err(|_| "PBS_PYTHON is not set".to_string())?;
    let out = Command::new(py)
        .current_dir(root)
        .env("PYTHONPATH", "models")
        .args(["-m", "tt.roofline", "--rows", "64", "4096"])
        .args(["--embd", &meta.n_embd.to_string()])
        .args(["--vocab", &meta.vocab_size.to_string()])
        .args(["--threads", &threads.to_string()])
        .output()
        .map_err(|e| format!("tt.roofline: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "tt.roofline failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("tt.roofline printed no JSON: {e}"))?;
    let rates = |rows: &str| -> Result<[f64; 4], String> {
        let mut r = [0.0; 4];
        for (i, s) in SHAPES.iter().enumerate() {
            r[i] = v["matmul_gflop_per_s"][rows][s]
                .as_f64()
                .ok_or_else(|| format!("tt.roofline: no rate for {rows} rows, {s}"))?;
        }
        Ok(r)
    };
    Ok(Rates {
        step: rates("64")?,
        pass: rates("4096")?,
        copy_gb_s: v["copy_gb_per_s"]
            .as_f64()
            .ok_or("tt.roofline: no copy rate")?,
    })
}

/// Seconds per row-token of the model's matrix products at `rates` (one per shape).
fn per_row_token(meta: &ModelMetadata, rates: &[f64; 4]) -> f64 {
    let (l, e, v1) = (
        meta.n_layer as f64,
        meta.n_embd as f64,
        meta.vocab_size as f64 + 1.0,
    );
    // Per layer: query, key, value and projection (E x E each), the MLP (E x 4E, 4E x E); then
    // the output head (E x V+1). Two FLOPs per multiply-add.
    let flops = [
        4.0 * 2.0 * e * e * l,
        2.0 * 4.0 * e * e * l,
        2.0 * 4.0 * e * e * l,
        2.0 * e * v1,
    ];
    flops.iter().zip(rates).map(|(f, r)| f / (r * 1e9)).sum()
}

/// The floor, in seconds, of the work `t` counts, and its two parts (compute, cache reads).
pub fn floor(meta: &ModelMetadata, t: &ModelTimings, rates: &Rates) -> (f64, f64, f64) {
    let (l, e) = (meta.n_layer as f64, meta.n_embd as f64);
    let step_tokens = t.decode_rows as f64;
    let pass_tokens = (t.prefill_tokens + t.extend_tokens) as f64;
    // Attention: q.k and the weighted sum of values, 2 * E FLOPs each per attended position.
    let attended = (t.prefill_attended + t.decode_attended + t.extend_attended) as f64;
    let attention = attended * l * 4.0 * e / (rates.step[0] * 1e9);
    let compute = step_tokens * per_row_token(meta, &rates.step)
        + pass_tokens * per_row_token(meta, &rates.pass)
        + attention;
    // Keys and values of every layer, f32.
    let bytes = t.cache_positions_read as f64 * l * 2.0 * e * 4.0;
    let memory = bytes / (rates.copy_gb_s * 1e9);
    (compute + memory, compute, memory)
}
