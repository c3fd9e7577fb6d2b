//! `experiments/table1-cost.toml` times every cell of `experiments/table1.toml` on 20 steps: its
//! rows and decoder entries must be Table 1's as written there (a copy, so it is checked here),
//! only the seeds, the episode length, the output and the name differ.

use std::path::Path;

fn config(name: &str) -> toml::Table {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../experiments")
        .join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The array `key` of `t`, every entry without its `seeds`.
fn entries(t: &toml::Table, key: &str) -> Vec<toml::Value> {
    let list = t[key]
        .as_array()
        .unwrap_or_else(|| panic!("`{key}` is an array"));
    list.iter()
        .map(|v| {
            let mut entry = v.as_table().expect("a table").clone();
            entry.remove("seeds");
            toml::Value::Table(entry)
        })
        .collect()
}

#[test]
fn the_cost_config_has_table_1s_rows_and_decoders() {
    // Against experiments/table1.toml itself.
    let (table1, cost) = (config("table1.toml"), config("table1-cost.toml"));
    assert_eq!(entries(&cost, "env"), entries(&table1, "env"));
    assert_eq!(entries(&cost, "decoder"), entries(&table1, "decoder"));
    assert_eq!(cost["runtime"], table1["runtime"]);
    assert_eq!(cost["episode_length"].as_integer(), Some(20));
}
