//! Running, resuming and determinism. The SIGKILL test kills a real child process (the
//! `experiments-synthetic` binary) mid-run and checks, by reading the raw records files, that
//! the restarted run completes every run id exactly once.

mod common;

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{raw_counts, scratch, setup, BASE};
use experiments::synthetic::{validators, SyntheticRunner};
use experiments::{Progress, RunOptions};

fn quiet() -> RunOptions {
    RunOptions {
        progress: Progress::Hidden,
        ..RunOptions::default()
    }
}

/// Only the runs of one dataset row.
fn row(dataset: &str) -> RunOptions {
    RunOptions {
        datasets: vec![dataset.into()],
        ..quiet()
    }
}

/// One shard, `"i/n"`.
fn in_shard(spec: &str) -> RunOptions {
    RunOptions {
        shard: Some(spec.parse().unwrap()),
        ..quiet()
    }
}

#[test]
fn run_then_rerun_skips_everything() {
    let dir = scratch("rerun");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    let s = experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    assert_eq!((s.total, s.skipped, s.completed), (42, 0, 42));
    let s = experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    assert_eq!((s.total, s.skipped, s.completed), (42, 42, 0));
    let counts = raw_counts(&exp.output);
    assert_eq!(counts.len(), 42);
    assert!(counts.values().all(|&c| c == 1));
    // Records carry provenance and the manifest exists.
    let rec = experiments::store::read_all(&exp.output)
        .unwrap()
        .into_values()
        .next()
        .unwrap()
        .record;
    assert_eq!(
        rec.provenance.versions["experiments"],
        env!("CARGO_PKG_VERSION")
    );
    assert_eq!(rec.provenance.versions["synthetic-runner"], "1");
    assert!(!rec.provenance.commit.is_empty());
    assert_eq!(rec.length, 20);
    assert_eq!(rec.series["effective_beam_width"].len(), 20);
    assert!(exp.output.join("manifest.json").exists());
}

#[test]
fn same_config_and_seed_give_identical_records() {
    // Different thread counts and output directories: only timings may differ.
    let a = scratch("det-a");
    let b = scratch("det-b");
    let ea = experiments::load(&setup(&a, BASE), validators()).unwrap();
    let eb = experiments::load(
        &setup(&b, &BASE.replace("threads = 2", "threads = 1")),
        validators(),
    )
    .unwrap();
    experiments::run(&ea, &SyntheticRunner, &quiet()).unwrap();
    experiments::run(&eb, &SyntheticRunner, &quiet()).unwrap();
    let ra = experiments::store::read_all(&ea.output).unwrap();
    let rb = experiments::store::read_all(&eb.output).unwrap();
    assert_eq!(ra.len(), 42);
    assert_eq!(ra.keys().collect::<Vec<_>>(), rb.keys().collect::<Vec<_>>());
    for (id, x) in &ra {
        assert_eq!(
            x.record.without_timing(),
            rb[id].record.without_timing(),
            "run {id}"
        );
    }
    // Different seeds do give different returns.
    let returns: std::collections::BTreeSet<u64> = ra
        .values()
        .map(|s| s.record.normalized_return.to_bits())
        .collect();
    assert_eq!(returns.len(), 42);
}

#[test]
fn torn_last_line_is_dropped_and_redone() {
    let dir = scratch("torn");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    let files = experiments::store::record_files(&exp.output).unwrap();
    let text = std::fs::read_to_string(&files[0]).unwrap();
    // Cut the file in the middle of its last record, as SIGKILL during the write would.
    let last_start = text[..text.len() - 1].rfind('\n').unwrap() + 1;
    let cut = last_start + (text.len() - last_start) / 2;
    std::fs::write(&files[0], &text[..cut]).unwrap();
    let done = experiments::store::read_all(&exp.output).unwrap();
    assert_eq!(done.len(), 41);
    let s = experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    assert_eq!((s.skipped, s.completed), (41, 1));
    assert_eq!(experiments::store::read_all(&exp.output).unwrap().len(), 42);
}

#[test]
fn a_damaged_complete_line_is_an_error_not_a_guess() {
    let dir = scratch("corrupt");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    let f = &experiments::store::record_files(&exp.output).unwrap()[0];
    let text = std::fs::read_to_string(f).unwrap();
    std::fs::write(f, format!("{{\"run_id\": 3}}\n{text}")).unwrap();
    let err = experiments::store::read_all(&exp.output).unwrap_err();
    assert!(
        err.to_string().contains(":1: not a valid episode record"),
        "{err}"
    );
}

#[test]
fn failed_episodes_are_reported_and_not_stored() {
    let dir = scratch("fail");
    let text = BASE.replace(
        "params = { beam_width = 4 }",
        "params = { beam_width = 4, fail = true }",
    );
    let exp = experiments::load(&setup(&dir, &text), validators()).unwrap();
    let err = experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap_err();
    match err {
        experiments::ExperimentError::Episodes {
            failed, attempted, ..
        } => assert_eq!((failed, attempted), (6, 42)),
        other => panic!("unexpected {other}"),
    }
    assert_eq!(experiments::store::read_all(&exp.output).unwrap().len(), 36);
}

#[test]
fn sigkill_mid_run_then_restart_loses_and_duplicates_nothing() {
    let dir = scratch("sigkill");
    // 42 episodes x 20 steps x 2 ms: about 1 s of work on 2 threads.
    let text = BASE
        .replace(
            "params = { beam_width = 4 }",
            "params = { beam_width = 4, delay_ms = 2 }",
        )
        .replace(
            "backend = \"clarabel\"",
            "backend = \"clarabel\"\ndelay_ms = 2",
        );
    let config = setup(&dir, &text);
    let exp = experiments::load(&config, validators()).unwrap();
    let bin = env!("CARGO_BIN_EXE_experiments-synthetic");
    let mut killed_after = Vec::new();
    // Kill twice at different points, then let the third run finish.
    for target in [5usize, 20] {
        let mut child = Command::new(bin)
            .args(["run", config.to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let n: usize = raw_counts(&exp.output).values().sum();
            if n >= target {
                break;
            }
            assert!(Instant::now() < deadline, "child made no progress");
            assert!(
                child.try_wait().unwrap().is_none(),
                "child finished before it was killed"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
        child.kill().unwrap(); // SIGKILL on Unix
        child.wait().unwrap();
        killed_after.push(raw_counts(&exp.output).values().sum::<usize>());
    }
    assert!(
        killed_after[0] < 42 && killed_after[1] < 42,
        "{killed_after:?}"
    );
    let status = Command::new(bin)
        .args(["run", config.to_str().unwrap()])
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let counts: BTreeMap<String, usize> = raw_counts(&exp.output);
    let expected: Vec<String> = experiments::expand(&exp)
        .into_iter()
        .map(|r| r.run_id)
        .collect();
    assert_eq!(counts.len(), expected.len());
    for id in &expected {
        assert_eq!(
            counts.get(id),
            Some(&1),
            "run {id} appears {:?} times",
            counts.get(id)
        );
    }
}

#[test]
fn runs_execute_seed_major_so_a_stopped_experiment_has_balanced_cells() {
    // One worker thread: the records file's line order is the execution order.
    let dir = scratch("seed-major");
    let config = BASE
        .replace("threads = 2", "threads = 1")
        .replace("seeds = [0, 1, 2]", "seeds = [2, 0, 1]");
    let exp = experiments::load(&setup(&dir, &config), validators()).unwrap();
    experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    let files = experiments::store::record_files(&exp.output).unwrap();
    assert_eq!(files.len(), 1);
    let seeds: Vec<u64> = experiments::store::read_file(&files[0])
        .unwrap()
        .into_iter()
        .map(|r| r.seed)
        .collect();
    // 2 envs x (1 beam + 6 pbs variants) = 14 runs per seed, seeds in the order written.
    let expected: Vec<u64> = [2u64, 0, 1]
        .iter()
        .flat_map(|&s| std::iter::repeat_n(s, 14))
        .collect();
    assert_eq!(seeds, expected);
}

#[test]
fn a_second_run_of_the_same_shard_is_refused_while_the_first_holds_it() {
    let dir = scratch("busy");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    std::fs::create_dir_all(&exp.output).unwrap();
    // What the first process holds (the lock is per open file, so this handle conflicts with
    // the one `run` opens even inside one process).
    let held =
        std::fs::File::create(exp.output.join(".lock-shard-0-of-1-halfcheetah-medium")).unwrap();
    held.lock().unwrap();
    let err = experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap_err();
    assert!(
        matches!(err, experiments::ExperimentError::Busy { .. }),
        "{err}"
    );
    assert!(err.to_string().contains("shard 0/1"), "{err}");
    assert!(experiments::store::read_all(&exp.output)
        .unwrap()
        .is_empty());
    // Another dataset row of the same shard is not blocked, and the shard runs once the lock
    // is released (shards of other counts: the next test).
    let hopper = row("hopper-medium");
    let s = experiments::run(&exp, &SyntheticRunner, &hopper).unwrap();
    assert_eq!(s.total, 21, "one row: 7 variants x 3 seeds");
    held.unlock().unwrap();
    let s = experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    assert_eq!(s.total, 42);
}

#[test]
fn a_shard_of_another_count_is_refused_while_an_overlapping_one_runs() {
    let dir = scratch("busy-count");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    std::fs::create_dir_all(&exp.output).unwrap();
    // A live `--shard 1/2` of the halfcheetah row: the whole experiment (0/1) and any shard of
    // three overlap it, so both refuse; a stale lock file of another count (nobody holds it)
    // blocks nothing.
    let held =
        std::fs::File::create(exp.output.join(".lock-shard-1-of-2-halfcheetah-medium")).unwrap();
    std::fs::File::create(exp.output.join(".lock-shard-0-of-5-hopper-medium")).unwrap();
    held.lock().unwrap();
    for shard in ["0/1", "2/3"] {
        let opts = in_shard(shard);
        let err = experiments::run(&exp, &SyntheticRunner, &opts).unwrap_err();
        assert!(
            matches!(err, experiments::ExperimentError::Busy { .. })
                && err.to_string().contains("shard-1-of-2-halfcheetah-medium"),
            "{err}"
        );
    }
    assert!(experiments::store::read_all(&exp.output)
        .unwrap()
        .is_empty());
    // The other half of the same count, and the hopper row at any count, run.
    let other = in_shard("0/2");
    assert!(experiments::run(&exp, &SyntheticRunner, &other).is_ok());
    let hopper = row("hopper-medium");
    assert_eq!(
        experiments::run(&exp, &SyntheticRunner, &hopper)
            .unwrap()
            .total,
        21
    );
    held.unlock().unwrap();
    assert_eq!(
        experiments::run(&exp, &SyntheticRunner, &quiet())
            .unwrap()
            .total,
        42
    );
}

#[test]
fn a_dataset_selection_runs_one_row_and_refuses_unknown_labels() {
    let dir = scratch("select");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    let only = row("halfcheetah-medium");
    let s = experiments::run(&exp, &SyntheticRunner, &only).unwrap();
    assert_eq!((s.total, s.completed), (21, 21));
    let records = experiments::store::read_all(&exp.output).unwrap();
    assert!(records
        .values()
        .all(|r| r.record.dataset == "halfcheetah-medium"));
    // The manifest still plans every row, and the listing shows the rest pending.
    let manifest = std::fs::read_to_string(exp.output.join("manifest.json")).unwrap();
    let m: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    assert_eq!(m["runs"].as_object().unwrap().len(), 42);
    let listing = experiments::dry_run(&exp, None, &[]).unwrap();
    assert!(
        listing.contains("42 runs in shard 0/1: 21 pending, 21 done"),
        "{listing}"
    );

    let bad = row("walker2d-medium");
    let err = experiments::run(&exp, &SyntheticRunner, &bad).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("no [[env]] has dataset \"walker2d-medium\"")
            && msg.contains("halfcheetah-medium, hopper-medium"),
        "{msg}"
    );
    assert!(experiments::dry_run(&exp, None, &["nope".into()]).is_err());
}

/// A stage of an experiment: only some decoder entries, only their first seeds (Table 1's
/// stage (a) is beam search and PBS at 10 of their 30 seeds); a later run plays the rest.
#[test]
fn a_decoder_and_seed_selection_runs_one_stage() {
    let dir = scratch("stage");
    let config = BASE.replace(
        "params = { beam_width = 4 }",
        "params = { beam_width = 4 }\nseeds = { start = 0, count = 5 }",
    );
    let exp = experiments::load(&setup(&dir, &config), validators()).unwrap();
    let stage = RunOptions {
        decoders: vec!["beam".into()],
        max_seeds: Some(2),
        ..quiet()
    };
    let s = experiments::run(&exp, &SyntheticRunner, &stage).unwrap();
    // 2 envs x beam x seeds 0 and 1.
    assert_eq!((s.total, s.completed), (4, 4));
    let records = experiments::store::read_all(&exp.output).unwrap();
    assert!(records
        .values()
        .all(|r| r.record.decoder == "beam" && r.record.seed < 2));
    // The rest: beam's seeds 2..5, PBS's 6 variants x 3 seeds, per env.
    let s = experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    assert_eq!((s.skipped, s.completed), (4, 2 * (3 + 18)));
    let bad = RunOptions {
        decoders: vec!["bem".into()],
        ..quiet()
    };
    let msg = experiments::run(&exp, &SyntheticRunner, &bad)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("no [[decoder]] is named \"bem\"") && msg.contains("beam, pbs"),
        "{msg}"
    );
}

/// BASE with every step sleeping `ms`, so an episode takes at least 20 * `ms`.
fn slowed(ms: u32) -> String {
    BASE.replace(
        "params = { beam_width = 4 }",
        &format!("params = {{ beam_width = 4, delay_ms = {ms} }}"),
    )
    .replace(
        "backend = \"clarabel\"",
        &format!("backend = \"clarabel\"\ndelay_ms = {ms}"),
    )
}

#[test]
fn a_start_limit_of_zero_starts_nothing_and_loses_nothing() {
    // Compared against the run without a limit: it must then do all 42 runs itself.
    let dir = scratch("start-limit-zero");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    let limited = RunOptions {
        stop_starting_after: Some(Duration::ZERO),
        ..quiet()
    };
    let s = experiments::run(&exp, &SyntheticRunner, &limited).unwrap();
    assert_eq!((s.total, s.completed, s.not_started), (42, 0, 42));
    assert!(s.records_files.is_empty());
    let s = experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    assert_eq!((s.skipped, s.completed, s.not_started), (0, 42, 0));
}

#[test]
fn a_start_limit_lets_running_episodes_finish_and_the_next_run_does_the_rest() {
    // 42 episodes of at least 200 ms on 2 threads need at least 4.2 s; the limit of 1 s
    // stops the run part-way. Every episode it started must be recorded whole, and the
    // records of both invocations together must equal an unlimited run's, run id by run id.
    let dir = scratch("start-limit");
    let exp = experiments::load(&setup(&dir, &slowed(10)), validators()).unwrap();
    let limited = RunOptions {
        stop_starting_after: Some(Duration::from_secs(1)),
        ..quiet()
    };
    let first = experiments::run(&exp, &SyntheticRunner, &limited).unwrap();
    assert!(first.not_started > 0, "{first:?}");
    assert_eq!(first.completed + first.not_started, 42, "{first:?}");
    let after_first = raw_counts(&exp.output);
    assert_eq!(after_first.len(), first.completed);
    let second = experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    assert_eq!(
        (second.skipped, second.completed, second.not_started),
        (first.completed, first.not_started, 0)
    );
    let counts = raw_counts(&exp.output);
    assert_eq!(counts.len(), 42);
    assert!(counts.values().all(|&c| c == 1));

    let whole = scratch("start-limit-whole");
    let reference = experiments::load(&setup(&whole, &slowed(10)), validators()).unwrap();
    experiments::run(&reference, &SyntheticRunner, &quiet()).unwrap();
    let split = experiments::store::read_all(&exp.output).unwrap();
    let unsplit = experiments::store::read_all(&reference.output).unwrap();
    assert_eq!(
        split.keys().collect::<Vec<_>>(),
        unsplit.keys().collect::<Vec<_>>()
    );
    for (id, rec) in &split {
        assert_eq!(
            rec.record.raw_return.to_bits(),
            unsplit[id].record.raw_return.to_bits(),
            "{id}"
        );
    }
}
