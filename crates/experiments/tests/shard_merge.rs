//! Sharding and merging: the shards of a config partition its runs, and merging the shards'
//! result directories reproduces an unsharded run record for record (apart from timings).

mod common;

use std::collections::BTreeSet;

use common::{scratch, setup, BASE};
use experiments::synthetic::{validators, SyntheticRunner};
use experiments::{Progress, RunOptions, Shard};

fn opts(shard: Option<Shard>) -> RunOptions {
    RunOptions {
        shard,
        progress: Progress::Hidden,
        ..RunOptions::default()
    }
}

#[test]
fn shards_partition_the_runs_and_merge_equals_unsharded() {
    let n = 3;
    let whole_dir = scratch("whole");
    let whole = experiments::load(&setup(&whole_dir, BASE), validators()).unwrap();
    experiments::run(&whole, &SyntheticRunner, &opts(None)).unwrap();

    let mut shard_dirs = Vec::new();
    let mut seen = BTreeSet::new();
    for i in 0..n {
        // Each shard on "its own machine": separate directory and output.
        let dir = scratch(&format!("shard{i}"));
        let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
        let s = experiments::run(
            &exp,
            &SyntheticRunner,
            &opts(Some(Shard { index: i, count: n })),
        )
        .unwrap();
        assert!(s.completed > 0, "shard {i} is empty");
        for id in experiments::store::read_all(&exp.output)
            .unwrap()
            .into_keys()
        {
            assert!(seen.insert(id.clone()), "run {id} in two shards");
            assert_eq!(experiments::shard::shard_of(&id, n), i);
        }
        shard_dirs.push(exp.output.clone());
    }
    assert_eq!(seen.len(), 42);

    let merged = scratch("merged").join("out");
    let s = experiments::merge::merge(&shard_dirs, &merged).unwrap();
    assert_eq!((s.records, s.added, s.duplicates), (42, 42, 0));
    let a = experiments::store::read_all(&whole.output).unwrap();
    let b = experiments::store::read_all(&merged).unwrap();
    assert_eq!(a.len(), b.len());
    for (id, x) in &a {
        assert_eq!(
            x.record.without_timing(),
            b[id].record.without_timing(),
            "run {id}"
        );
    }
    assert!(merged.join("manifest.json").exists());

    // Merging again is a no-op; merging an overlapping directory counts duplicates.
    let s = experiments::merge::merge(&shard_dirs, &merged).unwrap();
    assert_eq!((s.records, s.added), (42, 0));
    let s = experiments::merge::merge(std::slice::from_ref(&whole.output), &merged).unwrap();
    assert_eq!((s.records, s.added, s.duplicates), (42, 0, 42));
}

/// Runs the same config in two directories and applies `edit` to the first record of the
/// second; returns both output directories.
fn two_runs_with_one_record_edited(
    name: &str,
    edit: impl Fn(&mut serde_json::Value),
) -> [std::path::PathBuf; 2] {
    let a = scratch(&format!("{name}-a"));
    let b = scratch(&format!("{name}-b"));
    let ea = experiments::load(&setup(&a, BASE), validators()).unwrap();
    let eb = experiments::load(&setup(&b, BASE), validators()).unwrap();
    experiments::run(&ea, &SyntheticRunner, &opts(None)).unwrap();
    experiments::run(&eb, &SyntheticRunner, &opts(None)).unwrap();
    let f = &experiments::store::record_files(&eb.output).unwrap()[0];
    let text = std::fs::read_to_string(f).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut rec: serde_json::Value = serde_json::from_str(&lines[0]).unwrap();
    edit(&mut rec);
    lines[0] = rec.to_string();
    std::fs::write(f, lines.join("\n") + "\n").unwrap();
    [ea.output.clone(), eb.output.clone()]
}

#[test]
fn conflicting_duplicates_are_refused() {
    // Tamper with one return in b: same run id, different result.
    let dirs = two_runs_with_one_record_edited("conf", |rec| {
        rec["raw_return"] = serde_json::json!(-1.0);
    });
    let err = experiments::merge::merge(&dirs, &scratch("conf-m")).unwrap_err();
    assert!(err.to_string().contains("conflicting records"), "{err}");
}

#[test]
fn a_run_played_from_another_config_file_merges_as_a_duplicate() {
    // The same run played from a subset config (another experiment name, so another
    // config_hash) and by other code (commit): one run, not a conflict.
    let dirs = two_runs_with_one_record_edited("subset", |rec| {
        rec["experiment"] = serde_json::json!("one-decoder-subset");
        rec["provenance"]["config_hash"] = serde_json::json!("0123456789abcdef01234567");
        rec["provenance"]["commit"] = serde_json::json!("unknown");
    });
    let n = experiments::store::read_all(&dirs[0]).unwrap().len();
    let s = experiments::merge::merge(&dirs, &scratch("subset-m")).unwrap();
    assert_eq!((s.records, s.added, s.duplicates), (n, n, n));
}

#[test]
fn an_empty_shard_merges_as_nothing_and_a_stray_directory_is_refused() {
    // A shard that held no runs has a manifest and no records/: merging it with a full run
    // gives that run's records. A directory with neither is named in the error.
    let full = scratch("empty-full");
    let e = experiments::load(&setup(&full, BASE), validators()).unwrap();
    experiments::run(&e, &SyntheticRunner, &opts(None)).unwrap();
    let n = experiments::store::read_all(&e.output).unwrap().len();
    let empty = scratch("empty-shard");
    std::fs::write(empty.join("manifest.json"), "{}").unwrap();
    let out = scratch("empty-merged");
    let summary = experiments::merge::merge(&[empty.clone(), e.output.clone()], &out).unwrap();
    assert_eq!((summary.records, summary.added), (n, n));
    let stray = scratch("empty-stray");
    let err =
        experiments::merge::merge(std::slice::from_ref(&stray), &scratch("empty-m2")).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("not a results directory") && msg.contains("empty-stray"),
        "{msg}"
    );
}

#[test]
fn sharded_runs_can_share_one_output_directory() {
    let dir = scratch("shared-out");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    for i in 0..4 {
        experiments::run(
            &exp,
            &SyntheticRunner,
            &opts(Some(Shard { index: i, count: 4 })),
        )
        .unwrap();
    }
    let counts = common::raw_counts(&exp.output);
    assert_eq!(counts.len(), 42);
    assert!(counts.values().all(|&c| c == 1));
    let s = experiments::run(&exp, &SyntheticRunner, &opts(None)).unwrap();
    assert_eq!(s.completed, 0);
}

#[test]
fn a_merge_keeps_its_files_under_the_size_limit() {
    let whole_dir = scratch("whole-capped");
    let whole = experiments::load(&setup(&whole_dir, BASE), validators()).unwrap();
    experiments::run(&whole, &SyntheticRunner, &opts(None)).unwrap();
    let a = experiments::store::read_all(&whole.output).unwrap();
    let longest = a
        .values()
        .map(|s| serde_json::to_string(&s.record).unwrap().len() as u64 + 1)
        .max()
        .unwrap();
    let limit = 4 * longest;
    let merged = scratch("merged-capped").join("out");
    let s =
        experiments::merge::merge_with_limit(std::slice::from_ref(&whole.output), &merged, limit)
            .unwrap();
    assert_eq!((s.records, s.added), (42, 42));
    let files = experiments::store::record_files(&merged).unwrap();
    // Four records of at most `longest` bytes fit in each file: at least 42 / 4 files.
    assert!(files.len() >= 11, "{} files", files.len());
    for f in &files {
        let len = std::fs::metadata(f).unwrap().len();
        assert!(len <= limit, "{}: {len} > {limit}", f.display());
    }
    // Compared against the run as it wrote its records into one file.
    let b = experiments::store::read_all(&merged).unwrap();
    assert_eq!(a.len(), b.len());
    for (id, x) in &a {
        assert_eq!(x.record, b[id].record, "run {id}");
    }
}
