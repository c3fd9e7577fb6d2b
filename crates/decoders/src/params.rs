//! Typed parameters of decoders and QP backends. A TOML table resolves once into a typed value
//! (serde, unknown fields refused, defaults filled in), is checked (ranges, consistency, names
//! in the [`Registry`]), and writes back as the canonical table that records store and run ids
//! hash: every field present, numbers of float fields as floats (`delta = 1` and `delta = 1.0`
//! resolve alike), absent options as `"none"`.
//!
//! Errors name the field by its dotted path in the table (`delta`, `backend.eps`,
//! `retry_backends[1]`), taken from the deserializer's span ([`toml::de::Error::span`]) or the
//! check that failed, never from the text of a message.

use std::ops::Range;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use toml::de::{DeTable, DeValue};

use crate::config::TtSearchParams;
use crate::Registry;

/// A problem with a decoder's or backend's parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{reason}", field.as_ref().map(|f| format!("`{f}`: ")).unwrap_or_default())]
pub struct ParamError {
    /// Dotted path of the field inside the parameter table (`delta`, `backend.eps`,
    /// `retry_backends[0]`); `None` for the table as a whole.
    pub field: Option<String>,
    /// Why it is rejected, with the allowed values or range.
    pub reason: String,
}

impl ParamError {
    /// An error about `field`.
    pub fn field(field: impl Into<String>, reason: impl Into<String>) -> Self {
        ParamError {
            field: Some(field.into()),
            reason: reason.into(),
        }
    }

    /// The same error seen from the table that holds this one under `prefix` (`backend`,
    /// `retry_backends[1]`).
    pub fn under(self, prefix: &str) -> Self {
        ParamError {
            field: Some(match self.field {
                Some(f) if f.starts_with('[') => format!("{prefix}{f}"),
                Some(f) => format!("{prefix}.{f}"),
                None => prefix.to_string(),
            }),
            reason: self.reason,
        }
    }
}

/// The typed parameters of a registered decoder or backend.
///
/// A serde struct with `#[serde(deny_unknown_fields, default)]` and a `Default` of the
/// documented defaults gets [`Params::from_table`] and [`Params::to_table`] for free; override
/// [`Params::resolve`] for the checks its types cannot express.
pub trait Params: Serialize + DeserializeOwned + Default + Send + Sync + 'static {
    /// Reads the parameters from their TOML table; missing fields take their defaults.
    fn from_table(table: &toml::Table) -> Result<Self, ParamError> {
        read(table, &fields::<Self>(), &[])
    }

    /// The canonical table: every field, as [`Params::from_table`] reads it back.
    fn to_table(&self) -> toml::Table {
        write(self)
    }

    /// Checks ranges and consistency, resolves names through `registry` (PBS's backends) and
    /// fills in what depends on it. The default accepts the parameters as read.
    fn resolve(self, registry: &Registry) -> Result<Self, ParamError> {
        let _ = registry;
        Ok(self)
    }
}

/// The fields a decoder adds to TT's search parameters ([`TtSearchParams`]); the decoder's
/// parameters are then [`WithSearch<Self>`], read from one flat table.
pub trait Extension: Serialize + DeserializeOwned + Default + Send + Sync + 'static {
    /// Checks these fields, which may depend on the (already checked) search parameters. The
    /// default accepts them as read.
    fn resolve(self, search: &TtSearchParams, registry: &Registry) -> Result<Self, ParamError> {
        let _ = (search, registry);
        Ok(self)
    }
}

/// TT's search parameters and a decoder's own, written side by side in one TOML table
/// (`horizon = 5`, `beam_width = 32`, `delta = 1.0`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WithSearch<E> {
    /// TT's search parameters.
    pub search: TtSearchParams,
    /// The decoder's own.
    pub own: E,
}

impl<E: Extension> Params for WithSearch<E> {
    fn from_table(table: &toml::Table) -> Result<Self, ParamError> {
        let search_fields = TtSearchParams::field_names();
        let own_fields = fields::<E>();
        let (mut search, mut own) = (toml::Table::new(), toml::Table::new());
        for (k, v) in table {
            if search_fields.contains(k) {
                search.insert(k.clone(), v.clone());
            } else {
                own.insert(k.clone(), v.clone());
            }
        }
        Ok(WithSearch {
            search: TtSearchParams::read_table(&search, &own_fields)?,
            own: read(&own, &own_fields, &search_fields)?,
        })
    }

    fn to_table(&self) -> toml::Table {
        let mut t = self.search.to_table();
        t.extend(write(&self.own));
        t
    }

    fn resolve(self, registry: &Registry) -> Result<Self, ParamError> {
        let search = self.search.resolve(registry)?;
        let own = self.own.resolve(&search, registry)?;
        Ok(WithSearch { search, own })
    }
}

impl<E: Extension> Serialize for WithSearch<E> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.to_table().serialize(s)
    }
}

impl<'de, E: Extension> Deserialize<'de> for WithSearch<E> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let table = toml::Table::deserialize(d)?;
        Self::from_table(&table).map_err(serde::de::Error::custom)
    }
}

/// The field names of `T`: the keys of its default's table.
pub fn fields<T: Serialize + Default>() -> Vec<String> {
    write(&T::default()).keys().cloned().collect()
}

/// `value` as a TOML table.
///
/// # Panics
/// If `T` does not serialize to a table (a struct of TOML values always does).
pub fn write<T: Serialize>(value: &T) -> toml::Table {
    toml::Table::try_from(value).expect("parameters serialize to a TOML table")
}

/// Deserializes `T` from `table`. A key outside `allowed` is an unknown parameter (the error
/// lists `allowed` and `also`, the other fields of the same table); a type error names its field
/// through the deserializer's span in the table's text.
pub fn read<T: DeserializeOwned>(
    table: &toml::Table,
    allowed: &[String],
    also: &[String],
) -> Result<T, ParamError> {
    if let Some(k) = table.keys().find(|k| !allowed.contains(k)) {
        let mut all: Vec<&str> = allowed.iter().chain(also).map(String::as_str).collect();
        all.sort_unstable();
        return Err(ParamError::field(
            k,
            format!("unknown parameter; allowed: {}", all.join(", ")),
        ));
    }
    let text = toml::to_string(table).expect("a TOML table serializes");
    toml::from_str(&text).map_err(|e| ParamError {
        field: e.span().and_then(|s| field_at(&text, &s)),
        reason: e.message().trim().to_string(),
    })
}

/// The dotted path (`a.b`, `a[1]`) of the deepest key or value of `text` whose span contains
/// `span`.
fn field_at(text: &str, span: &Range<usize>) -> Option<String> {
    let root = DeTable::parse(text).ok()?;
    let mut best = None;
    walk_table(root.get_ref(), "", span, &mut best);
    best
}

fn contains(outer: &Range<usize>, inner: &Range<usize>) -> bool {
    outer.start <= inner.start && inner.end <= outer.end
}

fn walk_table(table: &DeTable<'_>, prefix: &str, span: &Range<usize>, best: &mut Option<String>) {
    for (key, value) in table {
        let path = if prefix.is_empty() {
            key.get_ref().to_string()
        } else {
            format!("{prefix}.{}", key.get_ref())
        };
        if contains(&key.span(), span) || contains(&value.span(), span) {
            *best = Some(path.clone());
        }
        walk_value(value.get_ref(), &path, span, best);
    }
}

fn walk_value(value: &DeValue<'_>, path: &str, span: &Range<usize>, best: &mut Option<String>) {
    match value {
        DeValue::Table(t) => walk_table(t, path, span, best),
        DeValue::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                let item_path = format!("{path}[{i}]");
                if contains(&item.span(), span) {
                    *best = Some(item_path.clone());
                }
                walk_value(item.get_ref(), &item_path, span, best);
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Default, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Inner {
        eps: f64,
    }

    #[derive(Debug, Default, Serialize, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Outer {
        delta: f64,
        names: Vec<String>,
        inner: Inner,
    }

    fn err(text: &str) -> ParamError {
        let t: toml::Table = text.parse().unwrap();
        read::<Outer>(&t, &fields::<Outer>(), &[]).unwrap_err()
    }

    #[test]
    fn errors_name_the_field_at_any_depth() {
        // Compared against the key the table was written with.
        assert_eq!(err("delta = \"x\"").field.as_deref(), Some("delta"));
        assert_eq!(err("names = [\"a\", 3]").field.as_deref(), Some("names[1]"));
        assert_eq!(
            err("inner = { eps = \"q\" }").field.as_deref(),
            Some("inner.eps")
        );
        assert_eq!(
            err("inner = { epz = 1 }").field.as_deref(),
            Some("inner.epz")
        );
        let e = err("deltta = 1");
        assert_eq!(e.field.as_deref(), Some("deltta"));
        assert!(e.reason.contains("allowed: delta, inner, names"), "{e}");
    }

    #[test]
    fn integers_read_as_floats() {
        let t: toml::Table = "delta = 1".parse().unwrap();
        let o: Outer = read(&t, &fields::<Outer>(), &[]).unwrap();
        assert_eq!(write(&o)["delta"], toml::Value::Float(1.0));
    }

    #[test]
    fn under_prefixes_the_path() {
        assert_eq!(
            ParamError::field("eps", "bad")
                .under("backend")
                .field
                .as_deref(),
            Some("backend.eps")
        );
        let whole = ParamError {
            field: None,
            reason: "bad".into(),
        };
        assert_eq!(
            whole.under("retry_backends[1]").field.as_deref(),
            Some("retry_backends[1]")
        );
    }
}
