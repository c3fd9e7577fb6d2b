//! Per-environment decoder parameters: `[env.params]` maps a decoder entry name to a table
//! laid over that entry's params for this environment only, e.g. TT's per-dataset search
//! settings (`beam = { horizon = 15, beam_width = 128 }` on Hopper while HalfCheetah keeps
//! horizon 5 and beam 32). Sweeps still vary the same decoders; a key may not be both
//! overridden and swept.

use std::collections::BTreeMap;

use crate::config::{DecoderEntry, Locator};
use crate::error::ConfigError;
use crate::sweep::Sweep;

/// Checks env `index`'s `[env.params]`: every key names a decoder entry, every value is a
/// table, and no overridden key is also swept. Returns decoder name -> override table.
pub(crate) fn env_overrides(
    loc: &Locator,
    index: usize,
    table: &toml::Table,
    decoders: &[DecoderEntry],
    sweeps: &[Sweep],
) -> Result<BTreeMap<String, toml::Table>, ConfigError> {
    let mut out = BTreeMap::new();
    for (name, value) in table {
        let path = format!("env[{index}].params.{name}");
        if !decoders.iter().any(|d| &d.name == name) {
            let names: Vec<&str> = decoders.iter().map(|d| d.name.as_str()).collect();
            return Err(loc.at(
                &path,
                format!(
                    "`{name}` is not a decoder entry name; allowed: {}",
                    names.join(", ")
                ),
            ));
        }
        let Some(over) = value.as_table() else {
            return Err(loc.at(
                &path,
                format!(
                    "the parameters of decoder `{name}` for this environment must be a table \
                     (e.g. {name} = {{ horizon = 15 }}), got {}",
                    value.type_str()
                ),
            ));
        };
        for sweep in sweeps.iter().filter(|s| &s.decoder == name) {
            if let Some(key) = overlapping_key(over, &sweep.key) {
                return Err(loc.at(
                    &format!("{path}.{key}"),
                    format!(
                        "`{key}` of decoder `{name}` is both set for this environment and swept \
                         (sweep.{name}.{}); remove one",
                        sweep.key
                    ),
                ));
            }
        }
        out.insert(name.clone(), over.clone());
    }
    Ok(out)
}

/// The dotted key of `over` that is `key` itself, a prefix of it, or lies under it.
fn overlapping_key(over: &toml::Table, key: &str) -> Option<String> {
    let (head, rest) = match key.split_once('.') {
        Some((h, r)) => (h, Some(r)),
        None => (key, None),
    };
    let value = over.get(head)?;
    match (value.as_table(), rest) {
        (Some(sub), Some(rest)) => overlapping_key(sub, rest).map(|k| format!("{head}.{k}")),
        _ => Some(head.to_string()),
    }
}

/// `base` with `over` laid on top: tables merge key by key, anything else is replaced.
pub fn overlay(base: &toml::Table, over: &toml::Table) -> toml::Table {
    let mut out = base.clone();
    for (key, value) in over {
        let merged = match (
            out.get(key).and_then(toml::Value::as_table),
            value.as_table(),
        ) {
            (Some(b), Some(o)) => toml::Value::Table(overlay(b, o)),
            _ => value.clone(),
        };
        out.insert(key.clone(), merged);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(s: &str) -> toml::Table {
        toml::from_str(s).unwrap()
    }

    #[test]
    fn overlay_replaces_scalars_and_merges_tables() {
        let base = table("horizon = 5\nbeam_width = 32\n[filter]\ntop_k = 4\ntop_p = 0.9\n");
        let over = table("horizon = 15\n[filter]\ntop_k = 8\n");
        let out = overlay(&base, &over);
        assert_eq!(
            out,
            table("horizon = 15\nbeam_width = 32\n[filter]\ntop_k = 8\ntop_p = 0.9\n")
        );
    }

    #[test]
    fn overlapping_keys_are_found_at_any_depth() {
        let over = table("delta = 1.0\n[filter]\ntop_k = 8\n");
        assert_eq!(overlapping_key(&over, "delta"), Some("delta".into()));
        assert_eq!(
            overlapping_key(&over, "filter.top_k"),
            Some("filter.top_k".into())
        );
        assert_eq!(overlapping_key(&over, "filter.top_p"), None);
        assert_eq!(overlapping_key(&over, "alpha"), None);
        let scalar = table("filter = 3\n");
        assert_eq!(
            overlapping_key(&scalar, "filter.top_k"),
            Some("filter".into())
        );
    }
}
