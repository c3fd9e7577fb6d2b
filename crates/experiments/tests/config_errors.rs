//! Config validation: every bad input is rejected before any work, at the right line and
//! column, naming the allowed values. Positions are checked against the literal text.

mod common;

use common::{scratch, setup, BASE};
use experiments::synthetic::validators;
use experiments::ConfigError;

/// Loads `BASE` with `from` replaced by `to`; returns (message, line, column) of the error.
fn error_of(from: &str, to: &str) -> (String, usize, usize) {
    assert!(BASE.contains(from), "fixture lacks {from:?}");
    let text = BASE.replacen(from, to, 1);
    let dir = scratch("cfgerr");
    let path = setup(&dir, &text);
    match experiments::load(&path, validators()) {
        Ok(_) => panic!("config with {to:?} was accepted"),
        Err(ConfigError::At {
            file,
            line,
            column,
            message,
        }) => {
            assert_eq!(file, path);
            (message, line, column)
        }
        Err(e) => panic!("unexpected error {e}"),
    }
}

/// 1-based (line, column) of the first occurrence of `needle` in the edited text.
fn pos(from: &str, to: &str, needle: &str) -> (usize, usize) {
    let text = BASE.replacen(from, to, 1);
    let off = text.find(needle).unwrap();
    let line = text[..off].matches('\n').count() + 1;
    let col = off - text[..off].rfind('\n').map_or(0, |i| i + 1) + 1;
    (line, col)
}

#[test]
fn base_config_is_valid() {
    let dir = scratch("cfgok");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    assert_eq!(exp.threads, 2);
    assert_eq!(exp.seeds, vec![0, 1, 2]);
    assert_eq!(exp.output, dir.join("out"));
}

#[test]
fn unknown_top_level_key() {
    let (msg, line, col) = error_of("threads = 2", "threads = 2\nthreds = 3");
    assert!(msg.contains("unknown field `threds`"), "{msg}");
    assert!(
        msg.contains("episode_length"),
        "lists the allowed keys: {msg}"
    );
    assert_eq!(
        (line, col),
        pos("threads = 2", "threads = 2\nthreds = 3", "threds")
    );
}

#[test]
fn wrong_type() {
    let (msg, line, col) = error_of("episode_length = 20", "episode_length = \"20\"");
    assert!(
        msg.contains("invalid type") && msg.contains("string"),
        "{msg}"
    );
    assert_eq!(
        (line, col),
        pos("episode_length = 20", "episode_length = \"20\"", "\"20\"")
    );
}

#[test]
fn out_of_range() {
    let (msg, line, col) = error_of("threads = 2", "threads = 0");
    assert!(
        msg.contains("out of range") && msg.contains("1..=1024"),
        "{msg}"
    );
    assert_eq!((line, col), (3, 11));
}

#[test]
fn unknown_runtime_lists_runtimes() {
    let to = "threads = 2\nruntime = \"ort\"";
    let (msg, line, col) = error_of("threads = 2", to);
    assert_eq!(msg, r#"unknown runtime "ort": allowed "onnx", "native""#);
    assert_eq!((line, col), pos("threads = 2", to, "\"ort\""));
}

#[test]
fn unknown_decoder_kind_lists_kinds() {
    let (msg, line, col) = error_of("kind = \"pbs\"", "kind = \"pbz\"");
    assert!(
        msg.contains("unknown decoder kind \"pbz\"") && msg.contains("beam, pbs, sampling"),
        "{msg}"
    );
    assert_eq!(
        (line, col),
        pos("kind = \"pbs\"", "kind = \"pbz\"", "\"pbz\"")
    );
}

#[test]
fn unknown_backend_is_reported_at_the_value() {
    let (msg, line, col) = error_of("backend = \"clarabel\"", "backend = \"gurobi\"");
    assert!(
        msg.contains("`backend`") && msg.contains("clarabel, osqp, native"),
        "{msg}"
    );
    assert_eq!(
        (line, col),
        pos(
            "backend = \"clarabel\"",
            "backend = \"gurobi\"",
            "\"gurobi\""
        )
    );
}

#[test]
fn unknown_param() {
    let (msg, line, col) = error_of("beam_width = 4\ndelta", "beam_widht = 4\ndelta");
    assert!(
        msg.contains("`beam_widht`") && msg.contains("unknown parameter"),
        "{msg}"
    );
    assert_eq!(
        (line, col),
        pos("beam_width = 4\ndelta", "beam_widht = 4\ndelta", "4\ndelta")
    );
}

#[test]
fn bad_sweep_value_points_into_the_sweep() {
    let (msg, line, col) = error_of("pbs.alpha = [0.25, 0.75]", "pbs.alpha = [0.25, -1.5]");
    assert!(
        msg.contains("`alpha`") && msg.contains(">= 0") && msg.contains("variant"),
        "{msg}"
    );
    assert_eq!(
        (line, col),
        pos(
            "pbs.alpha = [0.25, 0.75]",
            "pbs.alpha = [0.25, -1.5]",
            "-1.5"
        )
    );
}

#[test]
fn sweep_of_unknown_decoder() {
    let (msg, _, _) = error_of("pbs.alpha = [0.25, 0.75]", "pbss.alpha = [0.25, 0.75]");
    assert!(
        msg.contains("`pbss`") && msg.contains("allowed: beam, pbs"),
        "{msg}"
    );
}

#[test]
fn sweep_duplicates_and_mixed_types() {
    let (msg, _, _) = error_of("[0.1, 1.0, 10.0]", "[0.1, 0.1]");
    assert!(msg.contains("twice"), "{msg}");
    let (msg, _, _) = error_of("[0.1, 1.0, 10.0]", "[0.1, \"x\"]");
    assert!(msg.contains("mixes"), "{msg}");
}

#[test]
fn unknown_env_lists_envs() {
    let (msg, line, col) = error_of("id = \"Hopper-v5\"", "id = \"Hoper-v5\"");
    assert!(
        msg.contains("unknown environment \"Hoper-v5\"") && msg.contains("Walker2d-v5"),
        "{msg}"
    );
    assert_eq!((line, col), (13, 6));
}

#[test]
fn model_layout_mismatch() {
    let (msg, line, col) = error_of("model = \"models/hop\"", "model = \"models/walker\"");
    assert!(msg.contains("exported for \"Walker2d-v5\""), "{msg}");
    assert_eq!(
        (line, col),
        pos(
            "model = \"models/hop\"",
            "model = \"models/walker\"",
            "\"models/walker\""
        )
    );
}

#[test]
fn seeds_forms() {
    let (msg, _, _) = error_of("seeds = [0, 1, 2]", "seeds = [0, 1, 1]");
    assert!(msg.contains("seed 1 is listed twice"), "{msg}");
    let (msg, _, _) = error_of("seeds = [0, 1, 2]", "seeds = { start = 0, cont = 3 }");
    assert!(msg.contains("unknown field `cont`"), "{msg}");
    let dir = scratch("seedrange");
    let text = BASE.replace("seeds = [0, 1, 2]", "seeds = { start = 5, count = 3 }");
    let exp = experiments::load(&setup(&dir, &text), validators()).unwrap();
    assert_eq!(exp.seeds, vec![5, 6, 7]);
}

#[test]
fn duplicate_decoder_names_and_bad_baseline() {
    let (msg, _, _) = error_of("name = \"pbs\"", "name = \"beam\"");
    assert!(msg.contains("used twice"), "{msg}");
    let (msg, _, _) = error_of("[sweep]", "[report]\nbaseline = \"tt\"\n\n[sweep]");
    assert!(
        msg.contains("baseline \"tt\"") && msg.contains("allowed: beam, pbs"),
        "{msg}"
    );
}

#[test]
fn missing_file_is_a_read_error() {
    let err =
        experiments::load(std::path::Path::new("/nonexistent/x.toml"), validators()).unwrap_err();
    assert!(matches!(err, ConfigError::Read { .. }));
}

const HOP: &str = "model = \"models/hop\"\n";

#[test]
fn env_params_must_name_a_decoder() {
    let to = "model = \"models/hop\"\nparams = { bean = { beam_width = 2 } }\n";
    let (msg, line, col) = error_of(HOP, to);
    assert!(msg.contains("`bean` is not a decoder entry name"), "{msg}");
    assert!(msg.contains("allowed: beam, pbs"), "{msg}");
    assert_eq!((line, col), pos(HOP, to, "{ beam_width = 2 }"));
}

#[test]
fn env_params_of_a_decoder_must_be_a_table() {
    let to = "model = \"models/hop\"\nparams = { beam = 3 }\n";
    let (msg, line, col) = error_of(HOP, to);
    assert!(msg.contains("must be a table"), "{msg}");
    assert_eq!((line, col), pos(HOP, to, "3 }"));
}

#[test]
fn env_params_may_not_set_a_swept_key() {
    let to = "model = \"models/hop\"\nparams = { pbs = { delta = 5.0 } }\n";
    let (msg, line, col) = error_of(HOP, to);
    assert!(
        msg.contains("both set for this environment and swept"),
        "{msg}"
    );
    assert_eq!((line, col), pos(HOP, to, "5.0"));
}

#[test]
fn invalid_env_param_is_reported_at_the_env_table_with_the_env_named() {
    let to = "model = \"models/hop\"\nparams = { beam = { beam_width = 0 } }\n";
    let (msg, line, col) = error_of(HOP, to);
    assert!(msg.contains("in Hopper-v5 / hopper-medium"), "{msg}");
    assert!(msg.contains("expected an integer >= 1"), "{msg}");
    assert_eq!((line, col), pos(HOP, to, "0 }"));
}
