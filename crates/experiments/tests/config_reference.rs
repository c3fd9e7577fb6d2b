//! docs/config-reference.md against the schema: its full example parses with the real schema,
//! and its key table lists exactly the keys the schema accepts (`SCHEMA_KEYS`). `SCHEMA_KEYS`
//! is tied to the serde structs by the real loader: a config setting exactly those keys is
//! accepted, and the same config with any one of them misspelt is rejected.

mod common;

use std::collections::BTreeSet;

use experiments::validate::{DecoderValidator, EnvModelChecker, ModelInfo, ParamError, Validators};

const DOC: &str = include_str!("../../../docs/config-reference.md");

/// Accepts the built-in registry's decoder kinds with any params: their parameters are documented
/// (and checked) by the decoders crate, not by this reference.
struct AnyParams;

impl DecoderValidator for AnyParams {
    fn kinds(&self) -> Vec<String> {
        decoders::Registry::with_builtins()
            .decoder_kinds()
            .into_iter()
            .map(String::from)
            .collect()
    }
    fn resolve(&self, _: &str, params: &toml::Table) -> Result<toml::Table, ParamError> {
        Ok(params.clone())
    }
}

struct AnyModel;

impl EnvModelChecker for AnyModel {
    fn env_ids(&self) -> Vec<String> {
        ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"]
            .map(String::from)
            .to_vec()
    }
    fn check(
        &self,
        _: &str,
        _: &std::path::Path,
        _: experiments::ModelRuntime,
    ) -> Result<ModelInfo, String> {
        Ok(ModelInfo { hash: "doc".into() })
    }
}

fn full_example() -> &'static str {
    let start = DOC.find("## Full example").expect("a Full example section");
    let rest = &DOC[start..];
    let open = rest.find("```toml\n").unwrap() + "```toml\n".len();
    let close = rest[open..].find("```").unwrap();
    &rest[open..open + close]
}

#[test]
fn full_example_parses_and_expands_as_documented() {
    let dir = common::scratch("docref").join("experiments");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("ablation.toml");
    std::fs::write(&path, full_example()).unwrap();
    let v = Validators {
        decoders: &AnyParams,
        models: &AnyModel,
    };
    let exp = experiments::load(&path, v).unwrap();
    assert_eq!(exp.seeds.len(), 30);
    assert_eq!(
        experiments::expand(&exp).len(),
        780,
        "the doc says 780 runs"
    );
    assert!(DOC.contains("= 780 runs"));
}

#[test]
fn key_table_lists_exactly_the_schema_keys() {
    let table: BTreeSet<&str> = DOC
        .lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .filter_map(|l| l.split('`').next())
        .collect();
    let schema: BTreeSet<&str> = experiments::SCHEMA_KEYS.iter().copied().collect();
    assert_eq!(table, schema);
}

/// A config that sets every schema key once, each to a value other than its default, for the
/// real loader and the synthetic workload's validators (`experiments::synthetic`).
const EVERY_KEY: &str = r#"name = "every-key"
output = "out"
threads = 3
runtime = "native"
episode_length = 7
seeds = { start = 5, count = 3 }

[[env]]
id = "Hopper-v5"
dataset = "hopper-medium"
model = "models/hop"
params = { beam = { beam_width = 8 } }

[[decoder]]
name = "beam"
kind = "beam"
params = { beam_width = 4 }
seeds = { start = 5, count = 4 }

[[decoder]]
name = "pbs"
kind = "pbs"
params = { beam_width = 4, delta = 1.0, alpha = 0.5, backend = "native" }
seeds = { start = 5, count = 3 }

[sweep]
pbs.delta = [0.5, 2.0]

[report]
baseline = "pbs"
bootstrap_samples = 500
confidence = 0.9
seed = 11
"#;

/// Tables whose keys belong to something else (decoder parameters, sweep addresses).
const OPEN: &[&str] = &["env.params", "decoder.params", "sweep"];

/// The dotted key paths of `table` (an array of tables contributes its entries' keys under
/// its own name), not descending into the [`OPEN`] tables.
fn key_paths(table: &toml::Table, prefix: &str, out: &mut BTreeSet<String>) {
    for (k, v) in table {
        let path = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        if !OPEN.contains(&path.as_str()) {
            match v {
                toml::Value::Table(t) => key_paths(t, &path, out),
                toml::Value::Array(a) => a
                    .iter()
                    .filter_map(|e| e.as_table())
                    .for_each(|t| key_paths(t, &path, out)),
                _ => {}
            }
        }
        out.insert(path);
    }
}

/// Renames the key at dotted `path` (in every entry of an array of tables) to `to`.
fn rename(table: &mut toml::Table, path: &str, to: &str) {
    match path.split_once('.') {
        None => {
            let v = table.remove(path).expect("key present");
            table.insert(to.to_string(), v);
        }
        Some((head, rest)) => match table.get_mut(head).expect("key present") {
            toml::Value::Table(t) => rename(t, rest, to),
            toml::Value::Array(a) => a
                .iter_mut()
                .filter_map(|e| e.as_table_mut())
                .for_each(|t| rename(t, rest, to)),
            other => panic!("{head} is not a table: {other}"),
        },
    }
}

fn load(text: &str) -> Result<experiments::Experiment, experiments::ConfigError> {
    let dir = common::scratch("everykey");
    experiments::load(
        &common::setup(&dir, text),
        experiments::synthetic::validators(),
    )
}

#[test]
fn schema_keys_are_accepted_by_the_parser() {
    // Compared against the schema's own key list: the config sets exactly `SCHEMA_KEYS`.
    let table: toml::Table = EVERY_KEY.parse().unwrap();
    let mut paths = BTreeSet::new();
    key_paths(&table, "", &mut paths);
    let schema: BTreeSet<String> = experiments::SCHEMA_KEYS
        .iter()
        .map(|k| k.to_string())
        .collect();
    assert_eq!(paths, schema, "EVERY_KEY sets exactly the schema keys");

    // The real loader accepts it and every key took effect.
    let exp = load(EVERY_KEY).unwrap();
    assert_eq!(
        (exp.name.as_str(), exp.threads, exp.episode_length),
        ("every-key", 3, 7)
    );
    assert_eq!(exp.runtime, experiments::ModelRuntime::Native);
    assert!(exp.output.ends_with("out"));
    assert_eq!(exp.seeds, vec![5, 6, 7]);
    let env = &exp.envs[0];
    assert_eq!(
        (env.id.as_str(), env.dataset.as_str()),
        ("Hopper-v5", "hopper-medium")
    );
    assert!(env.model.ends_with("models/hop"));
    assert_eq!(env.params["beam"]["beam_width"].as_integer(), Some(8));
    let kinds: Vec<(&str, &str)> = exp
        .decoders
        .iter()
        .map(|d| (d.name.as_str(), d.kind.as_str()))
        .collect();
    assert_eq!(kinds, [("beam", "beam"), ("pbs", "pbs")]);
    assert_eq!(exp.decoders[1].params["backend"].as_str(), Some("native"));
    assert_eq!(exp.decoders[0].seeds, Some(vec![5, 6, 7, 8]));
    assert_eq!(exp.variants[1].len(), 2, "the sweep's two deltas");
    let r = &exp.report;
    assert_eq!(r.baseline.as_deref(), Some("pbs"));
    assert_eq!((r.bootstrap_samples, r.confidence, r.seed), (500, 0.9, 11));

    // Each key misspelt (last letter dropped) is rejected, naming the misspelling.
    for key in experiments::SCHEMA_KEYS {
        let leaf = key.rsplit('.').next().unwrap();
        let typo = &leaf[..leaf.len() - 1];
        let mut bad = table.clone();
        rename(&mut bad, key, typo);
        let text = toml::to_string(&bad).unwrap();
        match load(&text) {
            Ok(_) => panic!("{key} misspelt as {typo:?} was accepted:\n{text}"),
            Err(e) => assert!(
                e.to_string().contains(&format!("`{typo}`")),
                "{key} misspelt as {typo:?}: {e}"
            ),
        }
    }
}
