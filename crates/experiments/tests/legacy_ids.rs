//! Records made before run ids hashed resolved params carry legacy ids (a hash of the params as
//! written). `plan::legacy_run_id` must give exactly those ids, and a results directory of such
//! records must stay usable: its runs count as done, merge as duplicates of the same runs
//! played under new ids, and take the plan's labels in reports.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use common::{scratch, setup, BASE};
use experiments::plan::{expand, legacy_run_id, run_id, RunSpec};
use experiments::store::{read_all, read_file, record_files, RecordWriter};
use experiments::synthetic::{validators, SyntheticRunner};
use experiments::{EpisodeRecord, Experiment, Progress, RunOptions};

fn quiet() -> RunOptions {
    RunOptions {
        progress: Progress::Hidden,
        ..RunOptions::default()
    }
}

/// The spec a record was played from, as far as its id depends on it.
fn spec_of(r: &EpisodeRecord) -> RunSpec {
    RunSpec {
        run_id: String::new(),
        legacy_run_id: String::new(),
        env: r.env.clone(),
        dataset: r.dataset.clone(),
        model: PathBuf::new(),
        model_hash: r.provenance.model_hash.clone(),
        decoder: r.decoder.clone(),
        decoder_kind: r.decoder_kind.clone(),
        variant: r.variant.clone(),
        params: r.params.clone(),
        swept: r.swept.clone(),
        seed: r.seed,
        episode_length: r.episode_length,
        runtime: r.runtime,
    }
}

/// `params` with PBS's float fields `delta` and `alpha` as floats where they are integers.
fn float_weights(params: &toml::Table) -> toml::Table {
    let mut out = params.clone();
    for key in ["delta", "alpha"] {
        if let Some(toml::Value::Integer(i)) = params.get(key) {
            out.insert(key.into(), toml::Value::Float(*i as f64));
        }
    }
    out
}

#[test]
fn legacy_ids_reproduce_the_committed_records() {
    // Compared against the ids the previous code wrote into the committed results/*/records
    // (their params are as written in the configs). One known exception: the PBS records of
    // results/action-filter/records/paper.jsonl were copied with `jq` (see
    // experiments/action-filter.toml), which rewrote `delta = 1.0` as `1`; their ids hash the
    // float they were played with. Records made since ids hash the resolved params (their
    // `params` are resolved) carry current ids, checked as such.
    let results = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../results");
    let (mut checked, mut rewritten) = (0, Vec::new());
    for dir in std::fs::read_dir(&results).unwrap() {
        for file in record_files(&dir.unwrap().path()).unwrap() {
            for r in read_file(&file).unwrap() {
                checked += 1;
                if legacy_run_id(&spec_of(&r), &r.params) == r.run_id
                    || run_id(&spec_of(&r)) == r.run_id
                {
                    continue;
                }
                let id = legacy_run_id(&spec_of(&r), &float_weights(&r.params));
                assert_eq!(id, r.run_id, "{}", file.display());
                rewritten.push(file.strip_prefix(&results).unwrap().to_path_buf());
            }
        }
    }
    assert!(checked > 500, "only {checked} committed records");
    let jq = PathBuf::from("action-filter/records/paper.jsonl");
    assert_eq!(rewritten, vec![jq; 5]);
}

/// PBS's deltas written as integers: resolved, they are floats, so the legacy ids (of the
/// params as written) and the run ids differ in content, not only in the hash's version.
const INTEGER_DELTAS: &str = "pbs.delta = [1, 10]";

fn experiment(dir: &Path, output: &str, sweep: &str) -> Experiment {
    let text = BASE
        .replace("output = \"out\"", &format!("output = \"{output}\""))
        .replace("pbs.delta = [0.1, 1.0, 10.0]", sweep);
    experiments::load(&setup(dir, &text), validators()).unwrap()
}

/// Copies the records of `from` into `to` as the previous code stored them: under their legacy
/// ids, with the params as written.
fn legacy_copy(exp: &Experiment, from: &Path, to: &Path) {
    let runs: BTreeMap<String, RunSpec> = expand(exp)
        .into_iter()
        .map(|r| (r.run_id.clone(), r))
        .collect();
    let mut writer = RecordWriter::new(to, "legacy");
    for (_, stored) in read_all(from).unwrap() {
        let mut r = stored.record;
        let spec = &runs[&r.run_id];
        let env = exp.envs.iter().find(|e| e.dataset == r.dataset).unwrap();
        let (i, entry) = exp
            .decoders
            .iter()
            .enumerate()
            .find(|(_, d)| d.name == r.decoder)
            .unwrap();
        let variant = exp.variants[i]
            .iter()
            .find(|v| v.label == r.variant)
            .unwrap();
        r.params = env.resolve(&entry.name, &variant.params);
        r.run_id = spec.legacy_run_id.clone();
        assert_ne!(r.run_id, spec.run_id);
        writer.append(&r).unwrap();
    }
}

#[test]
fn records_under_legacy_ids_are_done_and_merge_as_the_same_runs() {
    let dir = scratch("legacy");
    let exp = experiment(&dir, "new", INTEGER_DELTAS);
    let s = experiments::run(&exp, &SyntheticRunner, &quiet()).unwrap();
    assert_eq!((s.total, s.completed), (30, 30));
    let old = dir.join("old");
    legacy_copy(&exp, &exp.output, &old);

    // A run into the legacy directory plays nothing: every run is there under its legacy id.
    let mut into_old = exp.clone();
    into_old.output = old.clone();
    assert!(experiments::dry_run(&into_old, None, &[])
        .unwrap()
        .contains("30 runs in shard 0/1: 0 pending, 30 done"));
    let s = experiments::run(&into_old, &SyntheticRunner, &quiet()).unwrap();
    assert_eq!((s.skipped, s.completed), (30, 0));

    // Merging the legacy records with the same runs under new ids keeps one of each.
    let merged = dir.join("merged");
    let m = experiments::merge::merge(&[exp.output.clone(), old.clone()], &merged).unwrap();
    assert_eq!((m.records, m.added, m.duplicates), (30, 30, 30));
    // A legacy record that disagrees with its run's new record is still a conflict.
    let edited = dir.join("edited");
    let mut writer = RecordWriter::new(&edited, "edited");
    for (_, s) in read_all(&old).unwrap() {
        let mut r = s.record;
        r.raw_return += 1.0;
        writer.append(&r).unwrap();
    }
    std::fs::copy(old.join("manifest.json"), edited.join("manifest.json")).unwrap();
    let e = experiments::merge::merge(&[exp.output.clone(), edited], &dir.join("conflict"))
        .unwrap_err();
    assert!(e.to_string().contains("conflict"), "{e}");
}

#[test]
fn reports_label_legacy_records_by_the_plan() {
    // The same runs under two labels: swept (`pbs[alpha=..,delta=1]`) in one experiment, with
    // delta fixed at 1 (`pbs[alpha=..]`) in the other. Legacy records of the first, copied into
    // the second's results, count as its runs and take its labels.
    let swept = experiment(&scratch("legacy-swept"), "out", "pbs.delta = [1]");
    experiments::run(&swept, &SyntheticRunner, &quiet()).unwrap();
    let text = BASE
        .replace("pbs.delta = [0.1, 1.0, 10.0]", "")
        .replace("delta = 1.0", "delta = 1");
    let fixed = experiments::load(&setup(&scratch("legacy-fixed"), &text), validators()).unwrap();
    legacy_copy(&swept, &swept.output, &fixed.output);
    let s = experiments::run(&fixed, &SyntheticRunner, &quiet()).unwrap();
    assert_eq!((s.total, s.skipped, s.completed), (18, 18, 0));
    let set = experiments::report::load_results(&fixed.output).unwrap();
    let labels: std::collections::BTreeSet<&str> =
        set.records.iter().map(|r| r.variant.as_str()).collect();
    assert_eq!(
        labels,
        ["beam", "pbs[alpha=0.25]", "pbs[alpha=0.75]"].into(),
        "{labels:?}"
    );
}
