//! Sweeps: grids over a decoder entry's parameters, addressed by dotted keys
//! (`pbs.delta = [0.01, 0.1, 1]` sweeps `delta` of the entry named `pbs`). Keys of one entry
//! form a Cartesian grid; entries are swept independently, so sweeping PBS does not multiply
//! the beam-search runs.

use std::collections::BTreeMap;

use crate::config::{DecoderEntry, Locator};
use crate::error::ConfigError;

/// One swept key.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    /// Decoder entry name.
    pub decoder: String,
    /// Dotted path inside that entry's params.
    pub key: String,
    /// Values, in the order written.
    pub values: Vec<toml::Value>,
}

/// A decoder entry with one combination of sweep values applied.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// Table label: the entry name, plus `[key=value,...]` when swept.
    pub label: String,
    /// The params as written: the entry's with the sweep values applied.
    pub params: toml::Table,
    /// The params resolved by the decoder registry in each environment (same order as
    /// [`crate::Experiment::envs`], after its `[env.params]`): what runs record, hash into
    /// their ids and build their decoder from.
    pub resolved: Vec<toml::Table>,
    /// The swept keys and the values this variant takes.
    pub swept: BTreeMap<String, toml::Value>,
    sources: BTreeMap<String, String>,
}

impl Variant {
    /// The config path that set `field` (a sweep value), if it was swept, for error positions.
    pub fn source_of(&self, field: &str) -> Option<String> {
        self.sources
            .iter()
            .find(|(key, _)| {
                field == key.as_str()
                    || field.starts_with(&format!("{key}."))
                    || field.starts_with(&format!("{key}["))
            })
            .map(|(_, src)| src.clone())
    }
}

/// Flattens `[sweep]` into keys, checking decoder names and value arrays.
pub(crate) fn parse_sweeps(
    loc: &Locator,
    table: &toml::Table,
    decoders: &[DecoderEntry],
) -> Result<Vec<Sweep>, ConfigError> {
    let mut out = Vec::new();
    for (name, value) in table {
        if !decoders.iter().any(|d| &d.name == name) {
            let names: Vec<&str> = decoders.iter().map(|d| d.name.as_str()).collect();
            return Err(loc.at(
                &format!("sweep.{name}"),
                format!(
                    "sweep key `{name}` does not start with a decoder entry name; allowed: {}",
                    names.join(", ")
                ),
            ));
        }
        let toml::Value::Table(inner) = value else {
            return Err(loc.at(
                &format!("sweep.{name}"),
                format!("sweep `{name}` needs a parameter: write `{name}.PARAM = [values...]`"),
            ));
        };
        flatten(loc, name, "", inner, &mut out)?;
    }
    Ok(out)
}

fn flatten(
    loc: &Locator,
    decoder: &str,
    prefix: &str,
    table: &toml::Table,
    out: &mut Vec<Sweep>,
) -> Result<(), ConfigError> {
    for (k, v) in table {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        let path = format!("sweep.{decoder}.{key}");
        match v {
            toml::Value::Table(t) => flatten(loc, decoder, &key, t, out)?,
            toml::Value::Array(values) => {
                if values.is_empty() {
                    return Err(loc.at(&path, format!("sweep `{decoder}.{key}` has no values")));
                }
                for (i, x) in values.iter().enumerate() {
                    if x.type_str() != values[0].type_str() {
                        return Err(loc.at(
                            &format!("{path}[{i}]"),
                            format!(
                                "sweep `{decoder}.{key}` mixes {} and {} values",
                                values[0].type_str(),
                                x.type_str()
                            ),
                        ));
                    }
                    if values[..i].contains(x) {
                        return Err(loc.at(
                            &format!("{path}[{i}]"),
                            format!("sweep `{decoder}.{key}` lists {x} twice"),
                        ));
                    }
                }
                out.push(Sweep {
                    decoder: decoder.to_string(),
                    key,
                    values: values.clone(),
                });
            }
            other => {
                return Err(loc.at(
                    &path,
                    format!(
                        "sweep `{decoder}.{key}` must be an array of values, got a {}",
                        other.type_str()
                    ),
                ))
            }
        }
    }
    Ok(())
}

/// Every variant of `entry` under `sweeps`: the Cartesian product of its swept keys, in the
/// order the keys and values were written (the first key varies slowest).
pub(crate) fn decoder_variants(
    loc: &Locator,
    entry: &DecoderEntry,
    sweeps: &[Sweep],
) -> Result<Vec<Variant>, ConfigError> {
    let mine: Vec<&Sweep> = sweeps.iter().filter(|s| s.decoder == entry.name).collect();
    let mut variants = vec![Variant {
        label: entry.name.clone(),
        params: entry.params.clone(),
        resolved: Vec::new(),
        swept: BTreeMap::new(),
        sources: BTreeMap::new(),
    }];
    for sweep in mine {
        let mut next = Vec::with_capacity(variants.len() * sweep.values.len());
        for base in &variants {
            for (i, value) in sweep.values.iter().enumerate() {
                let mut v = base.clone();
                let source = format!("sweep.{}.{}[{i}]", sweep.decoder, sweep.key);
                set_dotted(&mut v.params, &sweep.key, value.clone()).map_err(|why| {
                    loc.at(
                        &source,
                        format!("sweep `{}.{}`: {why}", sweep.decoder, sweep.key),
                    )
                })?;
                v.swept.insert(sweep.key.clone(), value.clone());
                v.sources.insert(sweep.key.clone(), source);
                next.push(v);
            }
        }
        variants = next;
    }
    for v in &mut variants {
        if !v.swept.is_empty() {
            let parts: Vec<String> = v
                .swept
                .iter()
                .map(|(k, x)| format!("{k}={}", plain(x)))
                .collect();
            v.label = format!("{}[{}]", entry.name, parts.join(","));
        }
    }
    Ok(variants)
}

/// A value as researchers write it in labels: strings without quotes.
pub fn plain(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn set_dotted(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<(), String> {
    let mut parts = key.split('.').peekable();
    let mut cur = table;
    while let Some(part) = parts.next() {
        if parts.peek().is_none() {
            cur.insert(part.to_string(), value);
            return Ok(());
        }
        let entry = cur
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match entry {
            toml::Value::Table(t) => t,
            other => {
                return Err(format!(
                    "`{part}` is a {} in params, not a table",
                    other.type_str()
                ))
            }
        };
    }
    Ok(())
}
