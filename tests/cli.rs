//! The `pbs` binary end to end: config errors point into the file, a tiny real experiment
//! (MuJoCo HalfCheetah + a random ONNX TT + beam and PBS) runs deterministically with
//! returns normalised as locomotion's D4RL function says, and `pbs report` writes its files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn pbs(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pbs"))
        .args(args)
        .env("CI", "1")
        .output()
        .expect("start pbs")
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A random TT with HalfCheetah's layout (K = 17, M = 6), written once per build tree by the
/// exporter the real models use.
fn test_model() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| make_test_model("hc", 17, 6))
}

/// The same for Hopper's layout (K = 11, M = 3).
fn hopper_test_model() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| make_test_model("hopper", 11, 3))
}

/// A random 2-layer, 64-wide TT with `k` observation and `m` action dimensions under target/.
fn make_test_model(tag: &str, k: usize, m: usize) -> PathBuf {
    let base = Path::new(ROOT).join(format!("target/test-models/cli-{tag}"));
    tt_model::testing::RandomTtModel::new(k, m)
        .make_in(&base)
        .expect("tt.make_test_model")
}

/// A fresh scratch directory under target/ for one test.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(ROOT).join("target/cli-tests").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn config(dir: &Path, output: &str, extra_top: &str) -> PathBuf {
    let model = test_model().display().to_string();
    let text = format!(
        r#"name = "cli-test"
output = "{output}"
threads = 2
episode_length = 4
seeds = [3, 4]
{extra_top}
[[env]]
id = "HalfCheetah-v5"
dataset = "halfcheetah-random-tt"
model = "{model}"

[[decoder]]
name = "beam"
kind = "beam"
params = {{ beam_width = 4, horizon = 2, n_expand = 2 }}

[[decoder]]
name = "pbs"
kind = "pbs"
params = {{ beam_width = 4, horizon = 2, n_expand = 2 }}
"#
    );
    let path = dir.join(format!("{output}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// Every record under `results/records/` (none when a shard held no runs and wrote none).
fn records(results: &Path) -> Vec<serde_json::Value> {
    let mut out: Vec<serde_json::Value> = Vec::new();
    let Ok(entries) = std::fs::read_dir(results.join("records")) else {
        return out;
    };
    for entry in entries {
        let text = std::fs::read_to_string(entry.unwrap().path()).unwrap();
        for line in text.lines().filter(|l| !l.trim().is_empty()) {
            out.push(serde_json::from_str(line).unwrap());
        }
    }
    out.sort_by_key(|r| r["run_id"].as_str().unwrap().to_string());
    out
}

#[test]
fn dry_run_points_at_a_bad_key() {
    // Compared against the position of the misspelt key in the file we wrote.
    let dir = scratch("bad-key");
    let path = config(&dir, "bad", "episode_lenght = 3\n");
    let out = pbs(&["dry-run", path.to_str().unwrap()]);
    assert!(!out.status.success(), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    let line = std::fs::read_to_string(&path)
        .unwrap()
        .lines()
        .position(|l| l.starts_with("episode_lenght"))
        .unwrap()
        + 1;
    let want = format!("{}:{line}:1:", path.display());
    assert!(err.contains(&want), "expected {want:?} in:\n{}", text(&out));
    assert!(err.contains("episode_lenght"), "{}", text(&out));
}

#[test]
fn missing_runtime_is_named() {
    // Without ONNX Runtime's location the error says which variable and where it comes from.
    let dir = scratch("no-ort");
    let path = config(&dir, "noort", "");
    let out = Command::new(env!("CARGO_BIN_EXE_pbs"))
        .args(["dry-run", path.to_str().unwrap()])
        .env_remove("ORT_DYLIB_PATH")
        .output()
        .unwrap();
    assert!(!out.status.success(), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("ORT_DYLIB_PATH is not set"),
        "{}",
        text(&out)
    );
}

#[test]
fn dry_run_lists_every_run() {
    // 1 env x 2 decoders x 2 seeds, as the config reference's expansion rule gives.
    let dir = scratch("dry-run");
    let path = config(&dir, "listing", "");
    let out = pbs(&["dry-run", path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let listing = String::from_utf8_lossy(&out.stdout);
    let pending = listing.lines().filter(|l| l.contains(" pending ")).count();
    assert_eq!(pending, 4, "{listing}");
}

/// The run ids `pbs dry-run` lists for the `pbs` decoder of experiments/quick.toml with its
/// params replaced by `params` (and the model by the test model of its layout).
fn quick_pbs_ids(dir: &Path, tag: &str, params: &str) -> Vec<String> {
    let quick = std::fs::read_to_string(Path::new(ROOT).join("experiments/quick.toml")).unwrap();
    let pbs_params =
        "name = \"pbs\"\nkind = \"pbs\"\nparams = { horizon = 5, beam_width = 32, n_expand = 2 }";
    assert!(quick.contains(pbs_params), "experiments/quick.toml changed");
    let body = quick
        .replace(
            pbs_params,
            &format!("name = \"pbs\"\nkind = \"pbs\"\nparams = {params}"),
        )
        .replace(
            "model = \"../models/halfcheetah-medium-v5-long\"",
            &format!("model = {:?}", test_model()),
        )
        .replace("output = \"../runs/quick\"", "output = \"out\"");
    let path = dir.join(format!("{tag}.toml"));
    std::fs::write(&path, body).unwrap();
    let out = pbs(&["dry-run", path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| l.split_whitespace().nth(5) == Some("pbs"))
        .map(|l| l.split_whitespace().next().unwrap().to_string())
        .collect()
}

#[test]
fn dry_run_gives_one_run_id_per_configuration() {
    // Compared across spellings of PBS's defaults (delta 1, alpha 0.1): one set of ids; another
    // delta gives others.
    let dir = scratch("spellings");
    let ids = quick_pbs_ids(&dir, "empty", "{}");
    assert_eq!(ids.len(), 3, "one per seed");
    for (tag, params) in [
        ("int", "{ delta = 1 }"),
        ("float", "{ delta = 1.0 }"),
        ("both", "{ delta = 1.0, alpha = 0.1 }"),
    ] {
        assert_eq!(quick_pbs_ids(&dir, tag, params), ids, "{params}");
    }
    let other = quick_pbs_ids(&dir, "other", "{ delta = 2.0 }");
    assert!(
        other.iter().all(|id| !ids.contains(id)),
        "{other:?} {ids:?}"
    );
}

#[test]
fn run_is_deterministic_normalised_and_reported() {
    let dir = scratch("run");
    let a = config(&dir, "a", "");
    let b = config(&dir, "b", "");
    for cfg in [&a, &b] {
        let out = pbs(&["run", cfg.to_str().unwrap()]);
        assert!(out.status.success(), "{}", text(&out));
    }
    // A rerun resumes: every run is already recorded, none is played again.
    let again = pbs(&["run", a.to_str().unwrap()]);
    assert!(again.status.success(), "{}", text(&again));
    let said = String::from_utf8_lossy(&again.stdout);
    assert!(
        said.contains("4 already done, 0 completed now"),
        "{}",
        text(&again)
    );
    // Nothing is left, and each cell is priced from its 2 finished episodes.
    let est = pbs(&["estimate", a.to_str().unwrap()]);
    let said = String::from_utf8_lossy(&est.stdout);
    assert!(est.status.success(), "{}", text(&est));
    assert!(said.contains("0 runs pending"), "{}", text(&est));
    assert_eq!(said.matches("2 finished").count(), 2, "{}", text(&est));
    let (ra, rb) = (records(&dir.join("a")), records(&dir.join("b")));
    assert_eq!(ra.len(), 4);
    let family = locomotion::EnvFamily::HalfCheetah;
    for r in &ra {
        let raw = r["raw_return"].as_f64().unwrap();
        assert!(raw.is_finite() && raw != 0.0, "{r}");
        // Compared against locomotion's D4RL normalisation, computed independently here.
        let norm = r["normalized_return"].as_f64().unwrap();
        assert_eq!(norm, locomotion::d4rl_normalized_score(family, raw));
        assert_eq!(r["length"], 4);
        assert_eq!(r["outcome"], "time_limit");
        let ebw = r["series"]["effective_beam_width"].as_array().unwrap();
        assert_eq!(ebw.len(), 4);
        // The per-step rewards add up to the return; one predicted return per plan.
        let rewards = r["series"]["reward"].as_array().unwrap();
        let sum: f64 = rewards.iter().map(|x| x.as_f64().unwrap()).sum();
        assert_eq!(rewards.len(), 4);
        assert!(
            (sum - raw).abs() <= 1e-9 * raw.abs().max(1.0),
            "{sum} vs {raw}"
        );
        let predicted = r["series"]["predicted_return"].as_array().unwrap();
        assert_eq!(predicted.len(), 4);
        assert!(predicted
            .iter()
            .all(|x| x.as_f64().is_some_and(f64::is_finite)));
        let components = r["timing"]["components_mean_s"].as_object().unwrap();
        for c in ["model", "env", "solver", "scoring", "other"] {
            assert!(components.contains_key(c), "{c} missing in {r}");
        }
    }
    // PBS episodes carry the portfolio's effective size, beam episodes do not.
    for r in &ra {
        let extra = &r["diagnostics"]["extra"];
        for key in [
            "mean_portfolio_effective_size",
            "mean_portfolio_mu",
            "mean_portfolio_sigma",
        ] {
            assert_eq!(extra[key].is_number(), r["decoder"] == "pbs", "{key}: {r}");
        }
        if r["decoder"] == "pbs" {
            assert!(
                extra["mean_portfolio_sigma"].as_f64().unwrap() >= 0.0,
                "{r}"
            );
        }
    }
    // Identical apart from timings: two independent processes, same config and seeds.
    let strip = |mut r: serde_json::Value| {
        r.as_object_mut().unwrap().remove("timing");
        r
    };
    for (x, y) in ra.into_iter().zip(rb) {
        assert_eq!(strip(x), strip(y));
    }

    let report = dir.join("report");
    let out = pbs(&[
        "report",
        dir.join("a").to_str().unwrap(),
        report.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let table = std::fs::read_to_string(report.join("table1.md")).unwrap();
    assert!(table.contains("halfcheetah-random-tt"), "{table}");
    assert!(table.contains("pbs") && table.contains("beam"), "{table}");
    let svgs: Vec<_> = std::fs::read_dir(report.join("plots"))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "svg"))
        .collect();
    assert!(!svgs.is_empty(), "no SVG plots in {}", report.display());
    for svg in svgs {
        let body = std::fs::read_to_string(svg.path()).unwrap();
        assert!(
            body.starts_with("<svg") || body.contains("<svg"),
            "{:?}",
            svg.path()
        );
    }
}

#[test]
fn shards_merge_into_the_whole_experiment() {
    // Compared against the experiment's expansion and an unsharded run: 2 shards together hold
    // each of the 4 runs exactly once, `pbs merge` of the two is idempotent, and the merged
    // records are the unsharded run's.
    let dir = scratch("shards");
    let s0 = config(&dir, "s0", "");
    let s1 = config(&dir, "s1", "");
    for (cfg, shard) in [(&s0, "0/2"), (&s1, "1/2")] {
        let out = pbs(&[
            "run",
            cfg.to_str().unwrap(),
            "--shard",
            shard,
            "--threads",
            "1",
        ]);
        assert!(out.status.success(), "{}", text(&out));
    }
    let (a, b) = (records(&dir.join("s0")), records(&dir.join("s1")));
    assert_eq!(a.len() + b.len(), 4);
    let merged = dir.join("merged");
    let (m, i0, i1) = (merged.join(""), dir.join("s0"), dir.join("s1"));
    for _ in 0..2 {
        let out = pbs(&[
            "merge",
            m.to_str().unwrap(),
            i0.to_str().unwrap(),
            i1.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", text(&out));
    }
    let all = records(&merged);
    assert_eq!(all.len(), 4);
    let mut ids: Vec<&str> = all.iter().map(|r| r["run_id"].as_str().unwrap()).collect();
    ids.dedup();
    assert_eq!(ids.len(), 4);
    // The same episodes as one unsharded run with two at once (so other ONNX Runtime thread
    // counts on machines with several cores): identical apart from timings and the recorded
    // thread count.
    let full = config(&dir, "full", "");
    let out = pbs(&["run", full.to_str().unwrap(), "--threads", "2"]);
    assert!(out.status.success(), "{}", text(&out));
    let strip = |mut r: serde_json::Value| {
        r.as_object_mut().unwrap().remove("timing");
        r["provenance"]["versions"]
            .as_object_mut()
            .unwrap()
            .remove("onnxruntime_intra_threads");
        r
    };
    for (x, y) in all.into_iter().zip(records(&dir.join("full"))) {
        assert_eq!(strip(x), strip(y));
    }
}

#[test]
fn slurm_script_runs_the_shards() {
    // Compared against Slurm's job-array syntax: tasks 0..n-1, each running `pbs run CONFIG
    // --shard $SLURM_ARRAY_TASK_ID/n` on the absolute config path.
    let dir = scratch("slurm");
    let cfg = config(&dir, "sl", "");
    let script = dir.join("job.sh");
    // `pbs slurm CONFIG --shards N --script job.sh EXTRA...`, and the script it wrote.
    let slurm = |shards: &str, extra: &[&str]| {
        let mut args = vec![
            "slurm",
            cfg.to_str().unwrap(),
            "--shards",
            shards,
            "--script",
            script.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let out = pbs(&args);
        let body = std::fs::read_to_string(&script).unwrap_or_default();
        (out, body)
    };
    let (out, body) = slurm("3", &[]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(body.contains("--array=0-2"), "{body}");
    assert!(body.contains(&cfg.display().to_string()), "{body}");
    assert!(body.contains("SLURM_ARRAY_TASK_ID"), "{body}");
    // Tasks need no environment from the submitting shell.
    assert!(body.contains("ORT_DYLIB_PATH=/"), "{body}");
    assert!(body.contains("PBS_GYM_ASSETS=/"), "{body}");
    assert!(!body.contains("--stop-starting-after"), "{body}");
    let (limited, body) = slurm("3", &["--stop-starting-after", "3h30m"]);
    assert!(limited.status.success(), "{}", text(&limited));
    assert!(
        body.contains("run ") && body.contains(" --stop-starting-after 3h30m --shard"),
        "{body}"
    );
    let (bad, _) = slurm("3", &["--stop-starting-after", "soon"]);
    assert!(!bad.status.success(), "{}", text(&bad));
    assert!(text(&bad).contains("stop-starting-after"), "{}", text(&bad));
    let (zero, _) = slurm("0", &[]);
    assert!(!zero.status.success(), "{}", text(&zero));
}

#[test]
fn shipped_configs_are_valid() {
    // Every experiments/*.toml, checked by the real decoder registry and env registry; the
    // models may not be trained or converted here, so each path is replaced by a test model
    // of the env's layout (Walker2d shares HalfCheetah's K = 17, M = 6) and the output by a
    // scratch directory.
    let dir = scratch("shipped");
    let mut checked = 0;
    for entry in std::fs::read_dir(Path::new(ROOT).join("experiments")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|x| x != "toml") {
            continue;
        }
        let mut env = String::new();
        let body: String = std::fs::read_to_string(&path)
            .unwrap()
            .lines()
            .map(|l| {
                if let Some(id) = l.strip_prefix("id = ") {
                    env = id.to_string();
                }
                if l.starts_with("model = ") {
                    let model = if env.contains("Hopper") {
                        hopper_test_model()
                    } else {
                        test_model()
                    };
                    format!("model = {model:?}")
                } else if l.starts_with("output = ") {
                    "output = \"out\"".to_string()
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n");
        let copy = dir.join(path.file_name().unwrap());
        std::fs::write(&copy, body).unwrap();
        let out = pbs(&["dry-run", copy.to_str().unwrap()]);
        assert!(out.status.success(), "{}: {}", path.display(), text(&out));
        checked += 1;
    }
    assert!(checked >= 4, "found {checked} configs");
}

#[test]
fn model_that_does_not_fit_its_env_is_refused() {
    // Compared against Hopper-v5's sizes (K = 11, M = 3) and the test model's (17, 6).
    let dir = scratch("misfit");
    let path = config(&dir, "misfit", "");
    let body = std::fs::read_to_string(&path)
        .unwrap()
        .replace("HalfCheetah-v5", "Hopper-v5");
    std::fs::write(&path, body).unwrap();
    let out = pbs(&["dry-run", path.to_str().unwrap()]);
    assert!(!out.status.success(), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    for want in [
        "observation_dim 17",
        "action_dim 6",
        "Hopper-v5 has observation_dim 11 and action_dim 3",
    ] {
        assert!(err.contains(want), "{want:?} missing: {}", text(&out));
    }
}

#[test]
fn a_model_the_native_runtime_cannot_run_is_refused_at_load() {
    // A format 3 copy of the test model (no weights file): ONNX Runtime plays it, the native
    // runtime cannot, and the config says so at `env[0].model` before any episode.
    let dir = scratch("native-format3");
    let copy = dir.join("format3");
    std::fs::create_dir_all(&copy).unwrap();
    for f in ["prefill.onnx", "decode.onnx", "extend.onnx"] {
        std::fs::copy(test_model().join(f), copy.join(f)).unwrap();
    }
    let meta = std::fs::read_to_string(test_model().join("model.json")).unwrap();
    let mut meta: serde_json::Value = serde_json::from_str(&meta).unwrap();
    meta["format_version"] = 3.into();
    meta.as_object_mut().unwrap().remove("weights");
    std::fs::write(copy.join("model.json"), meta.to_string()).unwrap();
    let path = config(&dir, "native", "runtime = \"native\"\n");
    let body = std::fs::read_to_string(&path)
        .unwrap()
        .replace(&test_model().display().to_string(), "format3");
    std::fs::write(&path, body).unwrap();
    let out = pbs(&["dry-run", path.to_str().unwrap()]);
    assert!(!out.status.success(), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    for want in [
        "native.toml:",
        "on native",
        "no weights file",
        "--add-weights",
    ] {
        assert!(err.contains(want), "{want:?} missing: {}", text(&out));
    }
    let onnx = std::fs::read_to_string(&path)
        .unwrap()
        .replace("runtime = \"native\"", "runtime = \"onnx\"");
    std::fs::write(&path, onnx).unwrap();
    let out = pbs(&["dry-run", path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
}
