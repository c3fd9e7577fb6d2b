//! One-token steps in a loop, for profiling a model path outside the search:
//!
//! ```text
//! cargo run --release -p tt-model --example step_loop -- DIR THREADS native|onnx ROWS
//! perf record target/release/examples/step_loop models/hopper-medium-v5-xl 1 native 256
//! ```
//!
//! Twenty times: `begin` on a random prefix of four transitions and three tokens (so the window
//! does not crop during the loop), then one-token steps of `ROWS` random tokens until the
//! window is full (the rows branch at the first step and then each continues alone). Prints
//! the wall time and the model's own counters.

use std::time::Instant;
use tt_model::{NativeModel, NativeOptions, OnnxModel, OnnxOptions, SequenceModel, Token};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 5 {
        eprintln!("usage: step_loop DIR THREADS native|onnx ROWS");
        std::process::exit(2);
    }
    let (dir, backend) = (&a[1], a[3].as_str());
    let threads: usize = a[2].parse().expect("THREADS is a number");
    let rows: usize = a[4].parse().expect("ROWS is a number");
    let mut m: Box<dyn SequenceModel> = if backend == "native" {
        let options = NativeOptions {
            threads,
            ..NativeOptions::default()
        };
        Box::new(NativeModel::load(dir, options).expect("a format 4 model"))
    } else {
        let options = OnnxOptions {
            intra_threads: threads,
            ..OnnxOptions::default()
        };
        Box::new(OnnxModel::load(dir, options).expect("a model"))
    };
    let (d, v) = (m.layout().transition_dim(), m.layout().vocab_size);
    let mut state = 1u64;
    let mut random = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((state >> 33) % v as u64) as Token
    };
    let prefix: Vec<Token> = (0..4 * d + 3).map(|_| random()).collect();
    let started = Instant::now();
    for _ in 0..20 {
        m.begin(&prefix, rows, 5 * d - 1).expect("begin");
        for _ in 0..d - 4 {
            let tokens: Vec<Token> = (0..rows).map(|_| random()).collect();
            m.step(&tokens).expect("step");
        }
    }
    let t = m.timings();
    println!(
        "{backend}, {threads} thread(s), {rows} rows: {:.3} s; one-token steps {:.3} s ({} rows, {} calls), re-fills {:.3} s, host {:.3} s",
        started.elapsed().as_secs_f64(),
        t.decode_time.as_secs_f64(),
        t.decode_rows,
        t.decode_runs,
        t.prefill_time.as_secs_f64(),
        t.host.as_secs_f64()
    );
}
