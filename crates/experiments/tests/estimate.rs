//! `estimate`: pending runs per cell and their core-hours. The expected figures are computed
//! here from the raw records files, parsed as plain JSON (not through the store), so the test
//! checks the estimate's grouping, selection and arithmetic against the records themselves.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{scratch, setup, BASE};
use experiments::estimate::{estimate, Basis};
use experiments::runner::Selection;
use experiments::synthetic::{validators, SyntheticRunner};
use experiments::{Progress, RunOptions};

/// Every complete record line under `output/records` as (dataset, variant) -> values of
/// `timing.<field>`.
fn raw_timings(output: &Path, field: &str) -> BTreeMap<(String, String), Vec<f64>> {
    let mut out: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for entry in std::fs::read_dir(output.join("records")).unwrap() {
        let text = std::fs::read_to_string(entry.unwrap().path()).unwrap();
        for line in text.lines() {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            let key = (
                v["dataset"].as_str().unwrap().to_string(),
                v["variant"].as_str().unwrap().to_string(),
            );
            out.entry(key)
                .or_default()
                .push(v["timing"][field].as_f64().unwrap());
        }
    }
    out
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

fn options(datasets: &[&str], max_seeds: Option<usize>) -> RunOptions {
    RunOptions {
        progress: Progress::Hidden,
        datasets: datasets.iter().map(|d| d.to_string()).collect(),
        max_seeds,
        ..RunOptions::default()
    }
}

#[test]
fn pending_runs_are_priced_at_their_cells_mean_episode() {
    let dir = scratch("estimate-finished");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    experiments::run(&exp, &SyntheticRunner, &options(&[], Some(2))).unwrap();

    let est = estimate(&exp, None, &Selection::default(), None).unwrap();
    let episode_s = raw_timings(&exp.output, "episode_s");
    // 2 datasets x (beam + 6 PBS variants) cells, 3 seeds each, 2 of them finished.
    assert_eq!(est.cells.len(), 14);
    assert_eq!(est.pending(), 14);
    assert_eq!(est.unpriced(), 0);
    let mut expected_s = 0.0;
    for cell in &est.cells {
        let finished = &episode_s[&(cell.dataset.clone(), cell.variant.clone())];
        assert_eq!(finished.len(), 2, "{cell:?}");
        assert_eq!((cell.runs, cell.done), (3, 2));
        match cell.basis {
            Some(Basis::Finished {
                episodes,
                mean_episode_s,
            }) => {
                assert_eq!(episodes, 2);
                assert!((mean_episode_s - mean(finished)).abs() < 1e-12);
            }
            other => panic!("{cell:?}: basis {other:?}"),
        }
        expected_s += mean(finished);
    }
    assert!((est.core_hours_left() - expected_s / 3600.0).abs() < 1e-12);
    assert!(est.render().contains("14 runs pending"));
}

#[test]
fn a_selection_prices_only_its_runs_from_every_finished_seed() {
    let dir = scratch("estimate-selection");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    experiments::run(&exp, &SyntheticRunner, &options(&[], Some(2))).unwrap();
    let decoders = ["beam".to_string()];
    let datasets = ["hopper-medium".to_string()];
    // The first seed only: both selected runs are done, none pending.
    let first = Selection {
        datasets: &datasets,
        decoders: &decoders,
        max_seeds: Some(1),
    };
    let est = estimate(&exp, None, &first, None).unwrap();
    assert_eq!(est.cells.len(), 1);
    assert_eq!((est.cells[0].runs, est.cells[0].done), (1, 1));
    assert_eq!(est.pending(), 0);
    // All seeds: one pending, priced from both finished seeds.
    let all = Selection {
        max_seeds: None,
        ..first
    };
    let est = estimate(&exp, None, &all, None).unwrap();
    let finished =
        &raw_timings(&exp.output, "episode_s")[&("hopper-medium".to_string(), "beam".to_string())];
    assert_eq!((est.cells[0].runs, est.cells[0].done), (3, 2));
    assert!((est.core_hours_left() - mean(finished) / 3600.0).abs() < 1e-12);
}

#[test]
fn cells_without_episodes_take_short_runs_step_times_or_stay_unpriced() {
    let dir = scratch("estimate-steps");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    experiments::run(
        &exp,
        &SyntheticRunner,
        &options(&["halfcheetah-medium"], None),
    )
    .unwrap();
    let est = estimate(&exp, None, &Selection::default(), None).unwrap();
    // Hopper's 7 cells have nothing finished: 21 runs pending and unpriced.
    assert_eq!((est.pending(), est.unpriced()), (21, 21));
    assert!(est
        .render()
        .contains("21 of them in cells with no finished episode"));

    // Short runs of the same cells, 5 steps each, in another results directory.
    let short_dir = scratch("estimate-short");
    let short_config = BASE
        .replace("episode_length = 20", "episode_length = 5")
        .replace("seeds = [0, 1, 2]", "seeds = [0]");
    let short = experiments::load(&setup(&short_dir, &short_config), validators()).unwrap();
    experiments::run(&short, &SyntheticRunner, &options(&["hopper-medium"], None)).unwrap();
    let est = estimate(&exp, None, &Selection::default(), Some(&short.output)).unwrap();
    assert_eq!(est.unpriced(), 0);
    let steps = raw_timings(&short.output, "step_mean_s");
    let episode_s = raw_timings(&exp.output, "episode_s");
    let mut expected_s = 0.0;
    for cell in &est.cells {
        let key = (cell.dataset.clone(), cell.variant.clone());
        match (cell.dataset.as_str(), cell.basis) {
            (
                "hopper-medium",
                Some(Basis::StepTimes {
                    steps: n, step_s, ..
                }),
            ) => {
                assert_eq!(n, 20, "the full episode length, not the short runs'");
                assert!((step_s - mean(&steps[&key])).abs() < 1e-12);
                expected_s += 3.0 * step_s * 20.0;
            }
            ("halfcheetah-medium", Some(Basis::Finished { .. })) => {
                assert_eq!(cell.pending(), 0);
                assert!(episode_s.contains_key(&key));
            }
            (_, other) => panic!("{cell:?}: basis {other:?}"),
        }
    }
    assert!((est.core_hours_left() - expected_s / 3600.0).abs() < 1e-12);
}

#[test]
fn a_step_times_directory_that_holds_no_results_is_refused_by_name() {
    let dir = scratch("estimate-bad");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    let missing = dir.join("no-such-results");
    let err = estimate(&exp, None, &Selection::default(), Some(&missing)).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("no-such-results") && msg.contains("not a results directory"),
        "{msg}"
    );
    let unknown = ["nope".to_string()];
    let err = estimate(
        &exp,
        None,
        &Selection {
            decoders: &unknown,
            ..Selection::default()
        },
        None,
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("no [[decoder]] is named \"nope\""),
        "{err}"
    );
}
