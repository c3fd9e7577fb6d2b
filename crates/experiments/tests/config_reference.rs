//! docs/config-reference.md against the schema: its full example parses with the real schema,
//! and its key table lists exactly the keys the schema accepts (`SCHEMA_KEYS`, which the
//! example and `deny_unknown_fields` tie to the serde structs).

mod common;

use std::collections::BTreeSet;

use experiments::validate::{DecoderValidator, EnvModelChecker, ModelInfo, ParamError, Validators};

const DOC: &str = include_str!("../../../docs/config-reference.md");

/// Accepts the decoders' registered kinds with any params: their parameters are documented
/// (and checked) by the decoders crate, not by this reference.
struct AnyParams;

impl DecoderValidator for AnyParams {
    fn kinds(&self) -> Vec<String> {
        ["beam", "diverse_beam", "sampling", "pbs"]
            .map(String::from)
            .to_vec()
    }
    fn validate(&self, _: &str, _: &toml::Table) -> Result<(), ParamError> {
        Ok(())
    }
}

struct AnyModel;

impl EnvModelChecker for AnyModel {
    fn env_ids(&self) -> Vec<String> {
        ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"]
            .map(String::from)
            .to_vec()
    }
    fn check(&self, _: &str, _: &std::path::Path) -> Result<ModelInfo, String> {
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

#[test]
fn schema_keys_are_accepted_by_the_parser() {
    // Every top-level and nested schema key appears in the example (or, for the seed range,
    // is its form), so deny_unknown_fields would have rejected a misspelt one.
    let example = full_example();
    for key in experiments::SCHEMA_KEYS {
        let leaf = key.rsplit('.').next().unwrap();
        assert!(
            example.contains(&format!("{leaf} ="))
                || example.contains(&format!("[{key}]"))
                || example.contains(&format!("[[{key}]]"))
                || example.contains(&format!("{leaf} = {{"))
                || example.contains(&format!("{{ {leaf} ="))
                || example.contains(&format!(", {leaf} =")),
            "{key} not in the full example"
        );
    }
}
