//! The decoder registry: the one place that maps a TOML name to a constructor. Registering a
//! new decoder is one line in [`REGISTRY`].

use crate::{ConfigError, Decoder};

/// A registered decoder: its TOML name and its constructor from the TOML table of its
/// parameters (without the `name` key).
#[derive(Debug, Clone, Copy)]
pub struct DecoderEntry {
    /// Name used in experiment files.
    pub name: &'static str,
    /// Builds the decoder from its parameter table.
    pub build: fn(toml::Table) -> Result<Box<dyn Decoder>, ConfigError>,
}

/// Every decoder an experiment file can name.
pub const REGISTRY: &[DecoderEntry] = &[
    DecoderEntry {
        name: "beam",
        build: crate::beam::build,
    },
    DecoderEntry {
        name: "diverse_beam",
        build: crate::diverse_beam::build,
    },
    DecoderEntry {
        name: "sampling",
        build: crate::sampling::build,
    },
    DecoderEntry {
        name: "pbs",
        build: crate::pbs::build,
    },
];

/// The registered names.
pub fn decoder_names() -> Vec<&'static str> {
    REGISTRY.iter().map(|e| e.name).collect()
}

/// Builds decoder `name` from its parameter `table` (missing fields take their defaults).
pub fn build_decoder(name: &str, table: toml::Table) -> Result<Box<dyn Decoder>, ConfigError> {
    let entry =
        REGISTRY
            .iter()
            .find(|e| e.name == name)
            .ok_or_else(|| ConfigError::UnknownDecoder {
                name: name.to_string(),
                allowed: decoder_names(),
            })?;
    (entry.build)(table)
}

/// Builds a decoder from a table holding `name = "..."` and its parameters.
pub fn build_decoder_from_table(mut table: toml::Table) -> Result<Box<dyn Decoder>, ConfigError> {
    match table.remove("name") {
        Some(toml::Value::String(name)) => build_decoder(&name, table),
        _ => Err(ConfigError::MissingName {
            allowed: decoder_names(),
        }),
    }
}
