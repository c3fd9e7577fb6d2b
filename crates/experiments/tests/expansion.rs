//! Sweep expansion and run ids: counts and labels follow the grid definition (Cartesian product
//! per decoder entry), and ids depend only on what determines an episode.

mod common;

use std::collections::BTreeSet;

use common::{scratch, setup, BASE};
use experiments::synthetic::validators;

fn runs_of(text: &str) -> Vec<experiments::RunSpec> {
    let dir = scratch("expand");
    // Same relative layout every time, so only the text differs.
    let exp = experiments::load(&setup(&dir, text), validators()).unwrap();
    experiments::expand(&exp)
}

#[test]
fn grid_is_per_decoder_cartesian_product() {
    let runs = runs_of(BASE);
    // 2 envs x (beam + 3 deltas x 2 alphas) x 3 seeds.
    assert_eq!(runs.len(), 2 * (1 + 6) * 3);
    let labels: BTreeSet<&str> = runs.iter().map(|r| r.variant.as_str()).collect();
    assert!(labels.contains("beam"));
    assert!(labels.contains("pbs[alpha=0.25,delta=0.1]"));
    assert!(labels.contains("pbs[alpha=0.75,delta=10.0]"));
    assert_eq!(labels.len(), 7);
    let r = runs
        .iter()
        .find(|r| r.variant == "pbs[alpha=0.75,delta=0.1]")
        .unwrap();
    assert_eq!(r.params["delta"].as_float(), Some(0.1));
    assert_eq!(r.params["alpha"].as_float(), Some(0.75));
    assert_eq!(
        r.params["backend"].as_str(),
        Some("clarabel"),
        "unswept params are kept"
    );
    let ids: BTreeSet<&str> = runs.iter().map(|r| r.run_id.as_str()).collect();
    assert_eq!(ids.len(), runs.len(), "run ids are unique");
}

#[test]
fn run_ids_ignore_formatting_but_not_content() {
    let base: BTreeSet<String> = runs_of(BASE).into_iter().map(|r| r.run_id).collect();
    // Reordered keys, comments and an inline table instead of a section: same runs.
    let reformatted = BASE
        .replace("[decoder.params]\nbeam_width = 4\ndelta = 1.0\nalpha = 0.5\nbackend = \"clarabel\"",
                 "# PBS with Clarabel\nparams = { backend = \"clarabel\", alpha = 0.5, delta = 1.0, beam_width = 4 }")
        .replace("threads = 2", "threads = 1");
    assert!(
        reformatted.contains("# PBS with Clarabel") && !reformatted.contains("[decoder.params]")
    );
    let same: BTreeSet<String> = runs_of(&reformatted)
        .into_iter()
        .map(|r| r.run_id)
        .collect();
    assert_eq!(base, same);
    // A different episode length changes every id.
    let longer: BTreeSet<String> =
        runs_of(&BASE.replace("episode_length = 20", "episode_length = 21"))
            .into_iter()
            .map(|r| r.run_id)
            .collect();
    assert!(base.is_disjoint(&longer));
    // Changing the beam width changes only beam runs (6 of them).
    let wider: BTreeSet<String> =
        runs_of(&BASE.replace("params = { beam_width = 4 }", "params = { beam_width = 5 }"))
            .into_iter()
            .map(|r| r.run_id)
            .collect();
    assert_eq!(base.difference(&wider).count(), 6);
}

#[test]
fn the_native_runtime_gets_its_own_ids_and_onnx_keeps_its() {
    // The reference is the id text as it was before `runtime` existed: writing the default
    // out must not move an id, while the native runtime (other float rounding) must move all.
    let base: BTreeSet<String> = runs_of(BASE).into_iter().map(|r| r.run_id).collect();
    let with_key = |runtime: &str| -> Vec<experiments::RunSpec> {
        runs_of(&BASE.replace(
            "threads = 2",
            &format!("threads = 2\nruntime = \"{runtime}\""),
        ))
    };
    let onnx: BTreeSet<String> = with_key("onnx").into_iter().map(|r| r.run_id).collect();
    assert_eq!(base, onnx);
    let native = with_key("native");
    assert!(native
        .iter()
        .all(|r| r.runtime == experiments::ModelRuntime::Native));
    let native: BTreeSet<String> = native.into_iter().map(|r| r.run_id).collect();
    assert_eq!(native.len(), base.len());
    assert!(base.is_disjoint(&native));
}

#[test]
fn dry_run_lists_every_run() {
    let dir = scratch("dry");
    let exp = experiments::load(&setup(&dir, BASE), validators()).unwrap();
    let text = experiments::dry_run(&exp, None, &[]).unwrap();
    for r in experiments::expand(&exp) {
        assert!(text.contains(&r.run_id), "missing {}", r.run_id);
    }
    assert!(
        text.contains("42 runs in shard 0/1: 42 pending, 0 done"),
        "{text}"
    );
    let shard: experiments::Shard = "1/3".parse().unwrap();
    let text = experiments::dry_run(&exp, Some(shard), &[]).unwrap();
    let listed = text.lines().filter(|l| l.contains(" pending ")).count();
    let expected = experiments::expand(&exp)
        .iter()
        .filter(|r| shard.contains(&r.run_id))
        .count();
    assert_eq!(listed, expected);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]

    /// For any grid shape, the expansion has the product of the value counts as variants, each
    /// label and run id distinct, and every variant carries exactly its grid point.
    #[test]
    fn any_grid_expands_to_its_product(sizes in proptest::collection::vec(1usize..4, 1..4), shards in 1u64..6) {
        let keys = ["delta", "alpha", "beam_width"];
        let mut sweep = String::from("[sweep]\n");
        for (k, n) in keys.iter().zip(&sizes) {
            let values: Vec<String> = (0..*n)
                .map(|i| if *k == "beam_width" { format!("{}", i + 1) } else { format!("{}", 0.1 * (i + 1) as f64) })
                .collect();
            sweep.push_str(&format!("pbs.{k} = [{}]\n", values.join(", ")));
        }
        let text = BASE[..BASE.find("[sweep]").unwrap()].to_string() + &sweep;
        let runs = runs_of(&text);
        let product: usize = sizes.iter().product();
        proptest::prop_assert_eq!(runs.len(), 2 * (1 + product) * 3);
        let labels: BTreeSet<&str> = runs.iter().map(|r| r.variant.as_str()).collect();
        proptest::prop_assert_eq!(labels.len(), 1 + product);
        for r in runs.iter().filter(|r| r.decoder == "pbs") {
            proptest::prop_assert_eq!(r.swept.len(), sizes.len());
            for (k, v) in &r.swept {
                proptest::prop_assert_eq!(r.params.get(k), Some(v));
            }
        }
        // Each run falls in exactly one of `shards` shards.
        for r in &runs {
            let owners = (0..shards).filter(|&i| experiments::Shard { index: i, count: shards }.contains(&r.run_id)).count();
            proptest::prop_assert_eq!(owners, 1);
        }
    }
}

#[test]
fn env_params_override_one_decoder_in_one_env_only() {
    let text = BASE.replace(
        "model = \"models/hop\"\n",
        "model = \"models/hop\"\nparams = { beam = { beam_width = 16, bonus = 2.0 } }\n",
    );
    let runs = runs_of(&text);
    assert_eq!(runs.len(), 2 * (1 + 6) * 3, "overrides add no runs");
    for r in &runs {
        let width = r.params["beam_width"].as_integer();
        match (r.env.as_str(), r.decoder.as_str()) {
            ("Hopper-v5", "beam") => {
                assert_eq!(width, Some(16));
                assert_eq!(r.params["bonus"].as_float(), Some(2.0));
            }
            _ => {
                assert_eq!(width, Some(4), "{} {}", r.env, r.variant);
                assert!(!r.params.contains_key("bonus"));
            }
        }
    }
    // Runs the override does not touch keep their ids; the overridden ones get new ids.
    let plain: BTreeSet<String> = runs_of(BASE).into_iter().map(|r| r.run_id).collect();
    let over: BTreeSet<String> = runs.into_iter().map(|r| r.run_id).collect();
    assert_eq!(plain.difference(&over).count(), 3, "Hopper beam x 3 seeds");
}

/// A decoder entry's own `seeds` replace the experiment's for that entry only (Table 1's 30
/// seeds for beam search and PBS, 10 for the others), and its runs keep their ids: a run is
/// the same run whichever seed list named it.
#[test]
fn a_decoder_can_have_its_own_seeds() {
    let own = BASE.replace(
        "params = { beam_width = 4 }",
        "params = { beam_width = 4 }\nseeds = { start = 0, count = 5 }",
    );
    let runs = runs_of(&own);
    let beam: BTreeSet<u64> = runs
        .iter()
        .filter(|r| r.decoder == "beam")
        .map(|r| r.seed)
        .collect();
    assert_eq!(beam, (0..5).collect());
    assert!(runs
        .iter()
        .filter(|r| r.decoder == "pbs")
        .all(|r| r.seed < 3));
    assert_eq!(runs.len(), 2 * (5 + 6 * 3));
    let base: BTreeSet<String> = runs_of(BASE).into_iter().map(|r| r.run_id).collect();
    let with: BTreeSet<String> = runs.into_iter().map(|r| r.run_id).collect();
    assert!(base.is_subset(&with));
}

#[test]
fn a_decoders_bad_seeds_are_named_at_their_position() {
    let dir = scratch("expand");
    let bad = BASE.replace(
        "params = { beam_width = 4 }",
        "params = { beam_width = 4 }\nseeds = [1, 1]",
    );
    let e = experiments::load(&setup(&dir, &bad), validators())
        .unwrap_err()
        .to_string();
    // Line 21 of the config, column 13: the second `1` of `seeds = [1, 1]`.
    assert!(e.contains(":21:13: seed 1 is listed twice"), "{e}");
}
