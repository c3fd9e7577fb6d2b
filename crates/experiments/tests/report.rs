//! Reports: Table 1 numbers against hand computation on a tiny record set, Welch's p-value
//! against scipy, and plots that are well-formed SVG (parsed by Python's XML parser).

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{scratch, setup, BASE};
use experiments::record::{EpisodeRecord, Provenance, TimingSummary};
use experiments::report::{write_report, ReportOptions};
use experiments::store::RecordWriter;
use experiments::synthetic::{validators, SyntheticRunner};
use experiments::{Diagnostics, Outcome, Progress, RunOptions};

fn record(dataset: &str, decoder: &str, seed: u64, ret: f64) -> EpisodeRecord {
    EpisodeRecord {
        run_id: format!("{dataset}-{decoder}-{seed}"),
        experiment: "hand".into(),
        env: "Hopper-v5".into(),
        dataset: dataset.into(),
        decoder: decoder.into(),
        decoder_kind: decoder.into(),
        variant: decoder.into(),
        params: toml::Table::new(),
        swept: BTreeMap::new(),
        seed,
        episode_length: 10,
        runtime: Default::default(),
        raw_return: ret * 10.0,
        normalized_return: ret,
        length: 10,
        outcome: Outcome::TimeLimit,
        diagnostics: Diagnostics::default(),
        series: BTreeMap::new(),
        replay: None,
        timing: TimingSummary::default(),
        provenance: Provenance {
            commit: "c".into(),
            versions: BTreeMap::new(),
            config_hash: "h".into(),
            model_hash: "m".into(),
        },
    }
}

const SCIPY_A: [f64; 10] = [19.8, 20.4, 19.6, 17.8, 18.5, 18.9, 18.3, 18.9, 19.5, 22.0];
const SCIPY_B: [f64; 20] = [
    28.2, 26.6, 20.1, 23.3, 25.2, 22.1, 17.7, 27.6, 20.6, 13.7, 23.2, 17.5, 20.6, 18.0, 23.9, 21.6,
    24.3, 20.4, 23.9, 13.3,
];

fn hand_results(dir: &Path) {
    let mut w = RecordWriter::new(dir, "hand");
    let cells: [(&str, &str, &[f64]); 6] = [
        ("a", "beam", &[1.0, 2.0, 3.0]),
        ("a", "pbs", &[2.0, 4.0]),
        ("b", "beam", &[10.0, 14.0]),
        ("b", "pbs", &[5.0, 5.0, 5.0]),
        ("c", "beam", &SCIPY_B),
        ("c", "pbs", &SCIPY_A),
    ];
    for (d, dec, rets) in cells {
        for (s, r) in rets.iter().enumerate() {
            w.append(&record(d, dec, s as u64, *r)).unwrap();
        }
    }
}

#[test]
fn table1_matches_hand_computation() {
    let dir = scratch("rep-hand");
    hand_results(&dir);
    let out = dir.join("report");
    write_report(&dir, &out, &ReportOptions::default()).unwrap();
    let md = std::fs::read_to_string(out.join("table1.md")).unwrap();
    // a: beam 1,2,3 -> 2 ± 1; pbs 2,4 -> 3 ± sqrt(2) = 1.41.
    assert!(md.contains("| a | 2.0 ± 1.0 | 3.0 ± 1.4 |"), "{md}");
    // b: beam 10,14 -> 12 ± 2.83; pbs 5,5,5 -> 5 ± 0.
    assert!(md.contains("| b | 12.0 ± 2.8 | 5.0 ± 0.0 |"), "{md}");
    // Independent check of the c cells and averages from the CSV.
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let sd = |x: &[f64]| {
        let m = mean(x);
        (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() as f64 - 1.0)).sqrt()
    };
    let beam_means = [2.0, 12.0, mean(&SCIPY_B)];
    let beam_sds = [1.0, 8f64.sqrt(), sd(&SCIPY_B)];
    let csv = std::fs::read_to_string(out.join("table1.csv")).unwrap();
    let row = |d: &str, dec: &str| -> (usize, f64, f64) {
        let l = csv
            .lines()
            .find(|l| l.starts_with(&format!("{d},{dec},")))
            .unwrap();
        let f: Vec<&str> = l.split(',').collect();
        (
            f[2].parse().unwrap(),
            f[3].parse().unwrap(),
            f[4].parse().unwrap(),
        )
    };
    let (n, m, s) = row("average", "beam");
    assert_eq!(n, 25);
    assert!(
        (m - mean(&beam_means)).abs() < 1e-9 && (s - mean(&beam_sds)).abs() < 1e-9,
        "{m} {s}"
    );
    let (n, m, s) = row("c", "pbs");
    assert_eq!(n, 10);
    assert!((m - mean(&SCIPY_A)).abs() < 1e-9 && (s - sd(&SCIPY_A)).abs() < 1e-9);
    assert!(
        md.contains(&format!("| average | {:.1} |", mean(&beam_means))),
        "{md}"
    );
}

#[test]
fn significance_matches_scipy() {
    let dir = scratch("rep-sig");
    hand_results(&dir);
    let out = dir.join("report");
    write_report(&dir, &out, &ReportOptions::default()).unwrap();
    let csv = std::fs::read_to_string(out.join("significance.csv")).unwrap();
    let l = csv.lines().find(|l| l.starts_with("c,pbs,")).unwrap();
    let f: Vec<f64> = l.split(',').skip(2).map(|x| x.parse().unwrap()).collect();
    // scipy 1.17.1: ttest_ind(SCIPY_A, SCIPY_B, equal_var=False):
    // statistic -2.225512039969852, pvalue 0.035484530830010394, df 24.524634944257343.
    let (diff, lo, hi, t, df, p) = (f[2], f[3], f[4], f[5], f[6], f[7]);
    assert!((t - -2.225512039969852).abs() < 1e-9);
    assert!((df - 24.524634944257343).abs() < 1e-9);
    assert!((p - 0.035484530830010394).abs() < 1e-7);
    assert!(
        lo < diff && diff < hi && hi < 0.0,
        "[{lo}, {hi}] around {diff}"
    );
    // b has a zero-variance pbs cell but beam varies: defined; identical data would not be.
    let md = std::fs::read_to_string(out.join("significance.md")).unwrap();
    assert!(md.contains("Against baseline `beam`"), "{md}");
}

fn assert_valid_svg(path: &Path, must_contain: &[&str]) {
    let text = std::fs::read_to_string(path).unwrap();
    for s in must_contain {
        assert!(text.contains(s), "{} lacks {s:?}", path.display());
    }
    let python = std::env::var("PBS_PYTHON").expect("PBS_PYTHON is set by .cargo/config.toml");
    let out = std::process::Command::new(python)
        .args([
            "-c",
            "import sys, xml.etree.ElementTree as E; r = E.parse(sys.argv[1]).getroot(); assert r.tag.endswith('svg'), r.tag",
        ])
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn plots_of_a_swept_run_are_valid_svg() {
    let dir = scratch("rep-plots");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    let opts = RunOptions {
        progress: Progress::Hidden,
        ..RunOptions::default()
    };
    experiments::run(&exp, &SyntheticRunner, &opts).unwrap();
    let out = dir.join("report");
    let files = write_report(
        &exp.output,
        &out,
        &ReportOptions::from_manifest(&exp.output).unwrap(),
    )
    .unwrap();
    let plots = out.join("plots");
    for d in ["halfcheetah-medium", "hopper-medium"] {
        assert_valid_svg(&plots.join(format!("density-{d}.svg")), &[d, "beam"]);
        assert_valid_svg(&plots.join(format!("returns-{d}.svg")), &[d]);
    }
    assert_valid_svg(
        &plots.join("ablation-pbs-delta.svg"),
        &["log10(delta)", "alpha=0.25", "beam (baseline)"],
    );
    assert_valid_svg(&plots.join("ablation-pbs-alpha.svg"), &["delta=0.1"]);
    assert_valid_svg(&plots.join("beam-width.svg"), &["effective beam width"]);
    assert_valid_svg(&plots.join("step-time.svg"), &["model", "solver", "env"]);
    assert!(files.len() >= 4 + 4 + 2);
    // Table columns follow config order: beam first, then the PBS grid.
    let md = std::fs::read_to_string(out.join("table1.md")).unwrap();
    assert!(
        md.starts_with("| dataset | beam | pbs[alpha=0.25,delta=0.1] |"),
        "{md}"
    );
}

#[test]
fn across_dataset_comparison_matches_table1_rows() {
    let dir = scratch("rep-avg");
    hand_results(&dir);
    let set = experiments::report::load_results(&dir).unwrap();
    let opts = ReportOptions::default();
    let avg = experiments::report::average_comparisons(&set, "beam", &opts);
    assert_eq!(avg.len(), 1);
    let a = &avg[0];
    let mean = |x: &[f64]| x.iter().sum::<f64>() / x.len() as f64;
    let sd = |x: &[f64]| {
        let m = mean(x);
        (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() as f64 - 1.0)).sqrt()
    };
    // Hand values: pbs means 3, 5, mean(A); beam means 2, 12, mean(B).
    assert_eq!(a.datasets, 3);
    assert!((a.average.0 - (3.0 + 5.0 + mean(&SCIPY_A)) / 3.0).abs() < 1e-9);
    assert!((a.average.1 - (2.0 + 12.0 + mean(&SCIPY_B)) / 3.0).abs() < 1e-9);
    assert!((a.average_std.0 - (2f64.sqrt() + 0.0 + sd(&SCIPY_A)) / 3.0).abs() < 1e-9);
    assert!((a.average_std.1 - (1.0 + 8f64.sqrt() + sd(&SCIPY_B)) / 3.0).abs() < 1e-9);
    let (lo, hi) = a.ci.unwrap();
    let diff = a.average.0 - a.average.1;
    assert!(lo < diff && diff < hi, "[{lo}, {hi}] around {diff}");
    let out = dir.join("report");
    write_report(&dir, &out, &opts).unwrap();
    let md = std::fs::read_to_string(out.join("significance.md")).unwrap();
    assert!(md.contains("## Across datasets"), "{md}");
    assert!(
        md.contains(&format!(
            "| pbs | 3 | {:.1} | {:.1} | {diff:+.2} |",
            a.average.0, a.average.1
        )),
        "{md}"
    );
}

#[test]
fn costs_average_components_and_compare_predictions_with_realised_returns() {
    // Two terminated 3-step episodes with gamma = 0.5 (every step usable): realised
    // returns-to-go by hand are [1 + 0.5*2 + 0.25*4, 2 + 0.5*4, 4] = [3, 4, 4] and
    // [0, 0, 2] from rewards [0, -1, 2] -> [0 - 0.5 + 0.5, -1 + 1, 2].
    let mut a = record("d", "beam", 0, 1.0);
    let mut b = record("d", "beam", 1, 2.0);
    for (r, rewards, predicted, model_s) in [
        (&mut a, [1.0, 2.0, 4.0], [3.0, 4.0, 4.0], 0.2),
        (&mut b, [0.0, -1.0, 2.0], [0.0, 0.0, 2.0], 0.4),
    ] {
        r.outcome = Outcome::Terminated;
        r.params.insert("discount".into(), toml::Value::Float(0.5));
        r.series.insert("reward".into(), rewards.to_vec());
        r.series
            .insert("predicted_return".into(), predicted.to_vec());
        r.timing.step_mean_s = model_s + 0.1;
        r.timing.components_mean_s.insert("model".into(), model_s);
        r.timing.components_mean_s.insert("env".into(), 0.1);
        r.diagnostics.mean_effective_beam_width = Some(model_s * 10.0);
    }
    let set = experiments::report::ResultSet::new(vec![a, b], None);
    let rows = experiments::report::cost_rows(&set);
    assert_eq!(rows.len(), 1);
    let r = &rows[0];
    assert_eq!(r.episodes, 2);
    assert!((r.step_s - 0.4).abs() < 1e-12);
    assert_eq!(r.components[0].0, "model");
    assert!((r.components[0].1 - 0.3).abs() < 1e-12);
    assert!((r.effective_beam_width.unwrap() - 3.0).abs() < 1e-12);
    let (pred, real, corr, n) = r.prediction.unwrap();
    assert_eq!(n, 6);
    assert!((pred - 13.0 / 6.0).abs() < 1e-12, "{pred}");
    assert!((real - 13.0 / 6.0).abs() < 1e-12, "{real}");
    assert!(
        (corr - 1.0).abs() < 1e-12,
        "predictions equal realised: {corr}"
    );
}

#[test]
fn records_of_one_dataset_from_two_models_are_refused() {
    let dir = scratch("rep-two-models");
    let mut w = RecordWriter::new(&dir, "hand");
    w.append(&record("a", "beam", 0, 1.0)).unwrap();
    let mut other = record("a", "beam", 1, 2.0);
    other.provenance.model_hash = "recalibrated".into();
    w.append(&other).unwrap();
    let err = write_report(&dir, &dir.join("report"), &ReportOptions::default()).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("Hopper-v5 / a come from 2 different models"),
        "{msg}"
    );
    assert!(msg.contains("recalibrated (1 episodes)"), "{msg}");
}

#[test]
fn copied_records_take_this_experiments_labels() {
    // Experiment A sweeps PBS (labels like `pbs[alpha=0.25,delta=0.1]`); experiment B fixes
    // the same parameters under the plain label `pbs`, so its runs have A's run ids. Records
    // copied from A into B's output are skipped by B's runner and must report under B's label.
    let dir = scratch("rep-relabel");
    let a = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    let opts = RunOptions {
        progress: Progress::Hidden,
        ..RunOptions::default()
    };
    experiments::run(&a, &SyntheticRunner, &opts).unwrap();
    let fixed = BASE
        .replace("output = \"out\"", "output = \"out-b\"")
        .replace("name = \"demo\"", "name = \"demo-b\"")
        .replace("delta = 1.0\nalpha = 0.5", "delta = 0.1\nalpha = 0.25")
        .replace(
            "[sweep]\npbs.delta = [0.1, 1.0, 10.0]\npbs.alpha = [0.25, 0.75]\n",
            "",
        );
    std::fs::write(dir.join("b.toml"), fixed).unwrap();
    let b = experiments::load(&dir.join("b.toml"), validators()).unwrap();
    let records_b = b.output.join("records");
    std::fs::create_dir_all(&records_b).unwrap();
    for f in std::fs::read_dir(a.output.join("records")).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, records_b.join(f.file_name().unwrap())).unwrap();
    }
    let summary = experiments::run(&b, &SyntheticRunner, &opts).unwrap();
    assert_eq!(summary.completed, 0, "every run of B was made by A");
    let set = experiments::report::load_results(&b.output).unwrap();
    let pbs = set.returns("hopper-medium", "pbs");
    assert_eq!(
        pbs.len(),
        3,
        "A's delta 0.1 / alpha 0.25 cell reports as B's pbs"
    );
    let column = set.columns.iter().find(|c| c.label == "pbs").unwrap();
    assert!(column.swept.is_empty(), "{column:?}");
    // A's other cells are not in B's plan and keep A's labels.
    assert!(set
        .columns
        .iter()
        .any(|c| c.label == "pbs[alpha=0.75,delta=10.0]"));

    // A damaged plan entry is an error naming the file and run, not a half-applied label.
    let path = b.output.join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let id = m["runs"]
        .as_object()
        .unwrap()
        .keys()
        .next()
        .unwrap()
        .clone();
    m["runs"][&id]["swept"] = serde_json::json!(["not", "a", "table"]);
    std::fs::write(&path, m.to_string()).unwrap();
    let err = experiments::report::load_results(&b.output)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("manifest.json")
            && err.contains(&format!("runs.{id}"))
            && err.contains("swept"),
        "{err}"
    );
}

#[test]
fn portfolio_rows_average_spreads_and_weigh_risk_by_delta() {
    // Hand-computed: two PBS episodes at delta 0.5 with mu spreads 2 and 4 (mean 3), sigma^2
    // spreads 10 and 30 (mean 20, risk spread 0.5 * 20 = 10), shortfalls 1 and 3 (mean 2);
    // correlations 0.5 and 1 (mean 0.75); executed / best predicted series [1, 2] / [3, 4] and [3] / [5]: means 2 and 4.
    // Beam's records carry no portfolio spreads and get no row.
    let mut recs = vec![record("d", "beam", 0, 1.0)];
    for (seed, mu, var, short, exec, best) in [
        (0, 2.0, 10.0, 1.0, vec![1.0, 2.0], vec![3.0, 4.0]),
        (1, 4.0, 30.0, 3.0, vec![3.0], vec![5.0]),
    ] {
        let mut r = record("d", "pbs", seed, 1.0);
        r.params.insert("delta".into(), toml::Value::Float(0.5));
        let extra = &mut r.diagnostics.extra;
        extra.insert("mean_portfolio_mu_spread".into(), mu);
        extra.insert("mean_portfolio_variance_spread".into(), var);
        extra.insert("mean_portfolio_mu_shortfall".into(), short);
        extra.insert("mean_portfolio_mu_sigma_corr".into(), mu / 4.0);
        r.series.insert("predicted_return".into(), exec);
        r.series.insert("best_predicted_return".into(), best);
        recs.push(r);
    }
    let set = experiments::report::ResultSet::new(recs, None);
    let rows = experiments::report::portfolio_rows(&set);
    assert_eq!(rows.len(), 1, "{rows:?}");
    let r = &rows[0];
    assert_eq!(
        (r.variant.as_str(), r.episodes, r.delta),
        ("pbs", 2, Some(0.5))
    );
    assert_eq!(
        (r.mu_spread, r.variance_spread, r.mu_shortfall),
        (3.0, 20.0, 2.0)
    );
    assert_eq!(r.risk_spread(), Some(10.0));
    assert_eq!(r.mu_sigma_corr, Some(0.75), "(0.5 + 1) / 2");
    assert_eq!(r.executed_best, Some((2.0, 4.0)));
}
