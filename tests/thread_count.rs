//! A run's numbers depend on nothing but its config: the same episode played with one and with
//! two model threads (ONNX Runtime's intra-op threads, or the native runtime's) must give the
//! same record, bit for bit, apart from its timings and the thread count it records. The
//! reference is the one-thread run itself: any value that differs is named with its path in the
//! record, so a failure says where the thread count leaked into the numbers (a reduction split
//! differently across threads).

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// The first place where `a` and `b` differ, as a path into the record and both values.
fn first_difference(a: &Value, b: &Value, path: &str) -> Option<String> {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.into_iter().find_map(|k| match (x.get(k), y.get(k)) {
                (Some(p), Some(q)) => first_difference(p, q, &format!("{path}.{k}")),
                _ => Some(format!("{path}.{k}: present in only one record")),
            })
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (p, q))| first_difference(p, q, &format!("{path}[{i}]"))),
        _ if a == b => None,
        _ => Some(format!("{path}: {a} (1 thread) against {b} (2 threads)")),
    }
}

/// The record's numbers: without its timings and the thread count it records.
fn numbers(mut record: Value) -> Value {
    let obj = record.as_object_mut().expect("a record is an object");
    obj.remove("timing");
    if let Some(v) = obj
        .get_mut("provenance")
        .and_then(|p| p.get_mut("versions"))
        .and_then(Value::as_object_mut)
    {
        v.remove("onnxruntime_intra_threads");
        v.remove("native_threads");
    }
    record
}

fn records(dir: &Path) -> Vec<Value> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir.join("records")).expect("records written") {
        let text = std::fs::read_to_string(entry.unwrap().path()).unwrap();
        out.extend(
            text.lines()
                .filter(|l| !l.trim().is_empty())
                .map(|l| serde_json::from_str::<Value>(l).unwrap()),
        );
    }
    out.sort_by_key(|r| r["run_id"].as_str().unwrap().to_string());
    out
}

fn play(config: &Path, intra_threads: &str) {
    let out = Command::new(env!("CARGO_BIN_EXE_pbs"))
        .args(["run", config.to_str().unwrap(), "--threads", "1"])
        .args(["--intra-threads", intra_threads])
        .env("CI", "1")
        .output()
        .expect("start pbs");
    assert!(
        out.status.success(),
        "pbs run --intra-threads {intra_threads}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Plays the same two episodes (beam search and PBS) on `runtime` at one and at two threads;
/// returns both runs' records, each sorted by run id.
fn play_at_one_and_two_threads(runtime: &str) -> [Vec<Value>; 2] {
    // A TT-sized random model (4 layers x 128, as TT's), so every product is large enough to
    // be split across two threads; TT's halfcheetah-medium search, whose steps cross crop
    // boundaries (cache re-fills) from the third planning step on.
    let model = tt_model::testing::RandomTtModel::tt_sized(17, 6)
        .make_in(&Path::new(ROOT).join("target/test-models/threads"))
        .expect("tt.make_test_model");
    let dir: PathBuf = Path::new(ROOT).join(format!("target/cli-tests/thread-count-{runtime}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut outputs = Vec::new();
    for threads in ["1", "2"] {
        // Byte-identical configs in two directories: only the thread count differs.
        let sub = dir.join(format!("threads-{threads}"));
        std::fs::create_dir_all(&sub).unwrap();
        let config = sub.join("config.toml");
        std::fs::write(
            &config,
            format!(
                r#"name = "thread-count"
output = "out"
runtime = "{runtime}"
episode_length = 6
seeds = [0]

[[env]]
id = "HalfCheetah-v5"
dataset = "halfcheetah-random-tt"
model = "{}"

[[decoder]]
name = "beam"
kind = "beam"
params = {{ horizon = 5, beam_width = 32, n_expand = 2 }}

[[decoder]]
name = "pbs"
kind = "pbs"
params = {{ horizon = 5, beam_width = 32, n_expand = 2 }}
"#,
                model.display()
            ),
        )
        .unwrap();
        play(&config, threads);
        outputs.push(records(&sub.join("out")));
    }
    let two = outputs.pop().unwrap();
    let one = outputs.pop().unwrap();
    [one, two]
}

/// Fails naming the first value that differs between the one- and two-thread records.
fn assert_same_numbers(runtime: &str, [one, two]: &[Vec<Value>; 2]) {
    assert_eq!(one.len(), 2, "one record per decoder");
    assert_eq!(one.len(), two.len());
    for (a, b) in one.iter().zip(two) {
        let (a, b) = (numbers(a.clone()), numbers(b.clone()));
        if let Some(diff) = first_difference(&a, &b, "record") {
            panic!("the thread count changed a record on {runtime}: {diff}");
        }
    }
}

#[test]
fn one_and_two_intra_op_threads_give_the_same_records() {
    let records = play_at_one_and_two_threads("onnx");
    assert_same_numbers("onnx", &records);
}

#[test]
fn one_and_two_native_threads_give_the_same_records() {
    let records = play_at_one_and_two_threads("native");
    assert_same_numbers("native", &records);
    // The records say which runtime made them, and its runs have their own ids.
    for r in &records[0] {
        assert_eq!(r["runtime"], "native");
        assert_eq!(r["provenance"]["versions"]["model_runtime"], "native");
        assert_eq!(r["provenance"]["versions"]["native_threads"], "1");
        assert!(r["provenance"]["versions"].get("onnxruntime").is_none());
    }
}

#[test]
fn first_difference_names_the_path() {
    // Written out by hand: the second element of a nested series differs.
    let a: Value = serde_json::json!({"series": {"reward": [1.0, 2.0]}, "seed": 0});
    let b: Value = serde_json::json!({"series": {"reward": [1.0, 2.5]}, "seed": 0});
    let diff = first_difference(&a, &b, "record").unwrap();
    assert!(diff.starts_with("record.series.reward[1]: 2.0"), "{diff}");
    assert_eq!(first_difference(&a, &a, "record"), None);
}
