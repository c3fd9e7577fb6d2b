//! Bad models and bad calls give typed errors that say what is wrong and where.

mod common;

use common::{repo_root, small_model};
use std::path::{Path, PathBuf};
use tt_model::{ModelError, OnnxModel, OnnxOptions, SequenceModel};

/// A private copy of the small model that a test may damage.
fn copy_model(tag: &str) -> PathBuf {
    let dst = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("tt-damaged-{tag}"));
    let _ = std::fs::remove_dir_all(&dst);
    std::fs::create_dir_all(&dst).unwrap();
    for f in [
        "model.json",
        "prefill.onnx",
        "decode.onnx",
        "extend.onnx",
        "weights.safetensors",
        "state.pt",
    ] {
        let src = small_model().join(f);
        if src.exists() {
            std::fs::copy(src, dst.join(f)).unwrap();
        }
    }
    dst
}

fn edit_json(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = dir.join("model.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, v.to_string()).unwrap();
}

fn load_error(dir: &Path, options: OnnxOptions) -> (String, String) {
    match OnnxModel::load(dir, options) {
        Err(ModelError::Load { path, reason }) => (path, reason),
        Err(other) => panic!("expected a load error, got {other}"),
        Ok(_) => panic!("a damaged model at {} loaded", dir.display()),
    }
}

#[test]
fn missing_model_names_the_file() {
    let (path, _) = load_error(Path::new("/nonexistent/model-dir"), OnnxOptions::default());
    assert!(path.ends_with("model.json"), "{path}");
}

#[test]
fn corrupt_graph_is_caught_by_checksum_and_by_the_runtime() {
    let dir = copy_model("corrupt");
    let p = dir.join("prefill.onnx");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 3]).unwrap();
    let (path, reason) = load_error(&dir, OnnxOptions::default());
    assert!(
        path.ends_with("prefill.onnx") && reason.contains("sha256"),
        "{path}: {reason}"
    );
    let unchecked = OnnxOptions {
        verify_checksums: false,
        ..OnnxOptions::default()
    };
    let (path, reason) = load_error(&dir, unchecked);
    assert!(
        path.ends_with("prefill.onnx") && reason.contains("ONNX Runtime"),
        "{path}: {reason}"
    );
}

#[test]
fn version_one_model_is_refused_with_the_re_export_command() {
    // Version 1 graphs copied the whole cache per step; the loader must not guess at them.
    let dir = copy_model("version1");
    edit_json(&dir, |v| v["format_version"] = 1.into());
    let (path, reason) = load_error(&dir, OnnxOptions::default());
    assert!(path.ends_with("model.json"), "{path}: {reason}");
    assert!(
        reason.contains("format_version")
            && reason.contains("python -m tt.export --model")
            && reason.contains(&dir.display().to_string()),
        "{reason}"
    );
}

#[test]
fn a_format_three_model_without_its_extend_graph_is_refused() {
    // model.json promises the extend graph: its entry missing, or the file swapped, is an error
    // naming the field or the file, never a silent fall-back to format 2's path.
    let dir = copy_model("no-extend-entry");
    edit_json(&dir, |v| {
        v["graphs"].as_object_mut().unwrap().remove("extend");
    });
    let (path, reason) = load_error(&dir, OnnxOptions::default());
    assert!(
        path.ends_with("model.json") && reason.contains("graphs.extend"),
        "{path}: {reason}"
    );
    let dir = copy_model("swapped-extend");
    std::fs::copy(dir.join("decode.onnx"), dir.join("extend.onnx")).unwrap();
    let (path, reason) = load_error(&dir, OnnxOptions::default());
    assert!(
        path.ends_with("extend.onnx") && reason.contains("sha256"),
        "{path}: {reason}"
    );
    let unchecked = OnnxOptions {
        verify_checksums: false,
        ..OnnxOptions::default()
    };
    let (path, reason) = load_error(&dir, unchecked);
    assert!(
        path.ends_with("extend.onnx") && reason.contains("input `tokens`"),
        "{path}: {reason}"
    );
}

#[test]
fn a_format_two_model_loads_without_the_extend_graph() {
    // Models exported before format 3 keep loading and run re-fills with single-token steps.
    let dir = copy_model("format2");
    std::fs::remove_file(dir.join("extend.onnx")).unwrap();
    std::fs::remove_file(dir.join("weights.safetensors")).unwrap();
    edit_json(&dir, |v| {
        v["format_version"] = 2.into();
        v["graphs"].as_object_mut().unwrap().remove("extend");
        v.as_object_mut().unwrap().remove("weights");
    });
    let model = OnnxModel::load(&dir, OnnxOptions::default()).expect("a format 2 model loads");
    assert!(!model.has_extend());
    let three = OnnxModel::load(small_model(), OnnxOptions::default()).unwrap();
    assert!(three.has_extend());
    assert_ne!(model.model_hash(), three.model_hash());
    // An extend entry in a format 2 file is a contradiction, named as such.
    let dir = copy_model("format2-with-extend");
    edit_json(&dir, |v| v["format_version"] = 2.into());
    let (path, reason) = load_error(&dir, OnnxOptions::default());
    assert!(
        path.ends_with("model.json") && reason.contains("graphs.extend"),
        "{path}: {reason}"
    );
}

#[test]
fn a_format_four_model_without_its_weights_is_refused() {
    // model.json promises the weights file: its entry missing is an error naming the field,
    // a damaged file one naming the file (for ONNX Runtime too: the file is in the model hash).
    let dir = copy_model("no-weights-entry");
    edit_json(&dir, |v| {
        v.as_object_mut().unwrap().remove("weights");
    });
    let (path, reason) = load_error(&dir, OnnxOptions::default());
    assert!(
        path.ends_with("model.json") && reason.contains("weights"),
        "{path}: {reason}"
    );
    let dir = copy_model("damaged-weights");
    let p = dir.join("weights.safetensors");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let (path, reason) = load_error(&dir, OnnxOptions::default());
    assert!(
        path.ends_with("weights.safetensors") && reason.contains("sha256"),
        "{path}: {reason}"
    );
    let unchecked = tt_model::NativeOptions {
        verify_checksums: false,
        ..tt_model::NativeOptions::default()
    };
    match tt_model::NativeModel::load(&dir, unchecked) {
        Err(ModelError::Load { path, reason }) => assert!(
            path.ends_with("weights.safetensors") && reason.contains("safetensors"),
            "{path}: {reason}"
        ),
        other => panic!("expected a load error, got {other:?}"),
    }
}

#[test]
fn metadata_that_disagrees_with_the_graph() {
    // Heads: 32 is divisible by 4 as well, so only the graph can tell.
    let dir = copy_model("heads");
    edit_json(&dir, |v| v["n_head"] = 4.into());
    let (path, reason) = load_error(&dir, OnnxOptions::default());
    assert!(path.ends_with(".onnx"), "{path}: {reason}");
    // Vocabulary: consistent within model.json (edges shortened), but not with the logits.
    let dir = copy_model("vocab");
    edit_json(&dir, |v| {
        v["vocab_size"] = 9.into();
        for e in v["bin_edges"].as_array_mut().unwrap() {
            e.as_array_mut().unwrap().pop();
        }
    });
    let (path, reason) = load_error(&dir, OnnxOptions::default());
    assert!(
        path.ends_with(".onnx") && reason.contains("10") && reason.contains("11"),
        "{path}: {reason}"
    );
    // A missing field is named.
    let dir = copy_model("field");
    edit_json(&dir, |v| {
        v.as_object_mut().unwrap().remove("bin_edges");
    });
    let (path, reason) = load_error(&dir, OnnxOptions::default());
    assert!(
        path.ends_with("model.json") && reason.contains("bin_edges"),
        "{path}: {reason}"
    );
    // Inconsistent dimensions are named.
    let dir = copy_model("dims");
    edit_json(&dir, |v| v["transition_dim"] = 8.into());
    let (_, reason) = load_error(&dir, OnnxOptions::default());
    assert!(reason.contains("transition_dim"), "{reason}");
}

#[test]
fn tokens_out_of_range_and_bad_calls() {
    let mut onnx = OnnxModel::load(small_model(), OnnxOptions::default()).unwrap();
    bad_calls(&mut onnx);
    let options = tt_model::NativeOptions::default();
    let mut native = tt_model::NativeModel::load(small_model(), options).unwrap();
    bad_calls(&mut native);
    let zero = tt_model::NativeOptions {
        threads: 0,
        ..tt_model::NativeOptions::default()
    };
    assert!(matches!(
        tt_model::NativeModel::load(small_model(), zero),
        Err(ModelError::InvalidCall(_))
    ));
}

/// Each bad call is a typed error, and the batch survives it.
fn bad_calls(m: &mut dyn SequenceModel) {
    assert!(matches!(m.step(&[0]), Err(ModelError::InvalidCall(_))));
    assert!(matches!(
        m.begin(&[0, 11], 2, 20),
        Err(ModelError::TokenOutOfRange {
            token: 11,
            max: 10,
            ..
        })
    ));
    assert!(matches!(
        m.begin(&[0, 1], 2, 200),
        Err(ModelError::InvalidCall(_))
    ));
    assert!(matches!(
        m.begin(&[0, 1], 2, 3),
        Err(ModelError::InvalidCall(_))
    ));
    m.begin(&[0, 1], 2, 20).unwrap();
    assert!(matches!(
        m.step(&[3, 12]),
        Err(ModelError::TokenOutOfRange {
            row: 1,
            token: 12,
            ..
        })
    ));
    assert!(matches!(m.step(&[3]), Err(ModelError::InvalidCall(_))));
    assert!(matches!(
        m.reorder(&[0, 2]),
        Err(ModelError::InvalidCall(_))
    ));
    assert!(matches!(m.reorder(&[]), Err(ModelError::InvalidCall(_))));
    // The state survives rejected calls.
    assert_eq!(m.step(&[3, 4]).unwrap().nrows(), 2);
    assert_eq!(m.history(1), &[0, 1, 4]);
}

#[test]
fn non_finite_logits_are_reported() {
    // A model whose embedding of bin 5 of dimension 1 is infinite: finite logits until a
    // window holds that token.
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("tt-nan");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let script = format!(
        "import torch, json\n\
         from tt.export import load_state, export_graphs, export_weights, write_model_json\n\
         m = load_state('{src}/state.pt')\n\
         meta = json.load(open('{src}/model.json'))\n\
         with torch.no_grad(): m.tok_emb.weight[5 + 1 * 10] = float('inf')\n\
         export_graphs(m, __import__('pathlib').Path('{dst}'))\n\
         export_weights(m, __import__('pathlib').Path('{dst}'))\n\
         write_model_json(m, __import__('pathlib').Path('{dst}'), meta['bin_edges'], name='nan')\n",
        src = small_model().display(),
        dst = dir.display()
    );
    let out = std::process::Command::new(std::env::var("PBS_PYTHON").unwrap())
        .current_dir(repo_root())
        .env("PYTHONPATH", "models")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut m = OnnxModel::load(&dir, OnnxOptions::default()).unwrap();
    m.begin(&[0], 3, 20).unwrap();
    match m.step(&[1, 5, 2]) {
        Err(ModelError::NonFiniteLogits { row: 1, .. }) => {}
        other => panic!("expected non-finite logits at row 1, got {other:?}"),
    }
    let mut m = tt_model::NativeModel::load(&dir, Default::default()).unwrap();
    m.begin(&[0], 3, 20).unwrap();
    match m.step(&[1, 5, 2]) {
        Err(ModelError::NonFiniteLogits { row: 1, .. }) => {}
        other => panic!("native: expected non-finite logits at row 1, got {other:?}"),
    }
}
