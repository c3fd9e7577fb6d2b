//! Decoder configuration from TOML: TT's search parameters (shared by the tree decoders), the
//! "none" spelling for optional filters, and table parsing with errors that list the fields.

use crate::filters::{Cdf, FilterChain, TopK};
use crate::{ConfigError, SearchConfig};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize};

/// TT's `beam_plan` parameters. Defaults are TT's locomotion defaults (horizon 15, beam 128,
/// n_expand 2, k_obs 1, k_act none, cdf_obs none, cdf_act 0.6, context 5, discount 0.99).
///
/// Optional filters are disabled in TOML with the string `"none"` (TOML has no null), e.g.
/// `cdf_act = "none"` for walker2d-medium-replay.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TtSearchParams {
    /// Planning horizon (transitions).
    pub horizon: usize,
    /// Beams kept after each prune.
    pub beam_width: usize,
    /// Children per beam per step.
    pub n_expand: usize,
    /// Top-k of observation tokens (1 = greedy).
    #[serde(deserialize_with = "none_or")]
    pub k_obs: Option<usize>,
    /// Top-k of action tokens.
    #[serde(deserialize_with = "none_or")]
    pub k_act: Option<usize>,
    /// TT cdf filter of observation tokens.
    #[serde(deserialize_with = "none_or")]
    pub cdf_obs: Option<f64>,
    /// TT cdf filter of action tokens.
    #[serde(deserialize_with = "none_or")]
    pub cdf_act: Option<f64>,
    /// Context window in transitions.
    pub max_context_transitions: usize,
    /// Discount of the return estimate.
    pub discount: f64,
}

impl Default for TtSearchParams {
    fn default() -> Self {
        Self {
            horizon: 15,
            beam_width: 128,
            n_expand: 2,
            k_obs: Some(1),
            k_act: None,
            cdf_obs: None,
            cdf_act: Some(0.6),
            max_context_transitions: 5,
            discount: 0.99,
        }
    }
}

impl TtSearchParams {
    /// Validates the parameters into a [`SearchConfig`] with TT's filter chains.
    pub fn build(&self, decoder: &'static str) -> Result<SearchConfig, ConfigError> {
        positive(decoder, "horizon", self.horizon)?;
        positive(decoder, "beam_width", self.beam_width)?;
        positive(decoder, "n_expand", self.n_expand)?;
        positive(
            decoder,
            "max_context_transitions",
            self.max_context_transitions,
        )?;
        check_discount(decoder, self.discount)?;
        Ok(SearchConfig {
            horizon: self.horizon,
            beam_width: self.beam_width,
            n_expand: self.n_expand,
            max_context_transitions: self.max_context_transitions,
            discount: self.discount,
            action_filters: FilterChain::tt(
                top_k(decoder, "k_act", self.k_act)?,
                cdf(decoder, "cdf_act", self.cdf_act)?,
            ),
            observation_filters: FilterChain::tt(
                top_k(decoder, "k_obs", self.k_obs)?,
                cdf(decoder, "cdf_obs", self.cdf_obs)?,
            ),
        })
    }
}

pub(crate) fn positive(
    decoder: &'static str,
    field: &'static str,
    x: usize,
) -> Result<(), ConfigError> {
    if x == 0 {
        return Err(value_err(decoder, field, "must be at least 1"));
    }
    Ok(())
}

pub(crate) fn check_discount(decoder: &'static str, g: f64) -> Result<(), ConfigError> {
    if !(g > 0.0 && g <= 1.0) {
        return Err(value_err(
            decoder,
            "discount",
            format!("{g} is not in (0, 1]"),
        ));
    }
    Ok(())
}

pub(crate) fn top_k(
    decoder: &'static str,
    field: &'static str,
    k: Option<usize>,
) -> Result<Option<TopK>, ConfigError> {
    k.map(|k| TopK::new(k).ok_or_else(|| value_err(decoder, field, "top-k must be at least 1")))
        .transpose()
}

pub(crate) fn cdf(
    decoder: &'static str,
    field: &'static str,
    c: Option<f64>,
) -> Result<Option<Cdf>, ConfigError> {
    c.map(|c| Cdf::new(c).ok_or_else(|| value_err(decoder, field, format!("{c} is not in [0, 1]"))))
        .transpose()
}

/// A [`ConfigError::Value`] for `field` of `decoder`.
pub fn value_err(
    decoder: &'static str,
    field: &'static str,
    reason: impl Into<String>,
) -> ConfigError {
    ConfigError::Value {
        decoder,
        field,
        reason: reason.into(),
    }
}

/// Deserializes `T` from `table`; errors name the decoder and (through serde) the allowed
/// fields.
pub fn parse<T: DeserializeOwned>(
    decoder: &'static str,
    table: toml::Table,
) -> Result<T, ConfigError> {
    table
        .try_into()
        .map_err(|e: toml::de::Error| ConfigError::Parse {
            decoder,
            message: e.message().trim().to_string(),
        })
}

/// Splits `table` into the decoder-specific `fields` (parsed as `E`) and the rest (parsed as
/// TT's search parameters), so the shared parameters are declared once and both halves still
/// reject unknown fields.
pub fn parse_with_search<E: DeserializeOwned>(
    decoder: &'static str,
    mut table: toml::Table,
    fields: &[&str],
) -> Result<(TtSearchParams, E), ConfigError> {
    let mut own = toml::Table::new();
    for f in fields {
        if let Some(v) = table.remove(*f) {
            own.insert((*f).to_string(), v);
        }
    }
    let search = parse::<TtSearchParams>(decoder, table).map_err(|e| match e {
        ConfigError::Parse { decoder, message } => ConfigError::Parse {
            decoder,
            message: format!("{message}, or one of the {decoder} fields {fields:?}"),
        },
        other => other,
    })?;
    Ok((search, parse(decoder, own)?))
}

/// An optional number that TOML spells as a number or `"none"`.
#[derive(Deserialize)]
#[serde(untagged)]
enum NoneOr<T> {
    Value(T),
    Word(String),
}

/// Deserializes a number, or the string `"none"` as `None`.
pub(crate) fn none_or<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    d: D,
) -> Result<Option<T>, D::Error> {
    match NoneOr::<T>::deserialize(d)? {
        NoneOr::Value(v) => Ok(Some(v)),
        NoneOr::Word(w) if w.eq_ignore_ascii_case("none") => Ok(None),
        NoneOr::Word(w) => Err(serde::de::Error::custom(format!(
            "expected a number or \"none\", found {w:?}"
        ))),
    }
}
