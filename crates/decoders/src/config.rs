//! TT's search parameters (shared by the tree decoders), the checks of the fields decoders
//! share, and the `"none"` spelling of optional numbers (TOML has no null).

use crate::filters::{Cdf, FilterChain, TopK};
use crate::params::{ParamError, Params};
use crate::{Registry, SearchConfig};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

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
    #[serde(deserialize_with = "none_or", serialize_with = "none_word")]
    pub k_obs: Option<usize>,
    /// Top-k of action tokens.
    #[serde(deserialize_with = "none_or", serialize_with = "none_word")]
    pub k_act: Option<usize>,
    /// TT cdf filter of observation tokens.
    #[serde(deserialize_with = "none_or", serialize_with = "none_word")]
    pub cdf_obs: Option<f64>,
    /// TT cdf filter of action tokens.
    #[serde(deserialize_with = "none_or", serialize_with = "none_word")]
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
    /// The [`SearchConfig`] with TT's filter chains; `Err` names the first field out of range.
    pub fn search_config(&self) -> Result<SearchConfig, ParamError> {
        positive("horizon", self.horizon)?;
        positive("beam_width", self.beam_width)?;
        positive("n_expand", self.n_expand)?;
        positive("max_context_transitions", self.max_context_transitions)?;
        check_discount(self.discount)?;
        Ok(SearchConfig {
            horizon: self.horizon,
            beam_width: self.beam_width,
            n_expand: self.n_expand,
            max_context_transitions: self.max_context_transitions,
            discount: self.discount,
            action_filters: FilterChain::tt(
                top_k("k_act", self.k_act)?,
                cdf("cdf_act", self.cdf_act)?,
            ),
            observation_filters: FilterChain::tt(
                top_k("k_obs", self.k_obs)?,
                cdf("cdf_obs", self.cdf_obs)?,
            ),
        })
    }
}

impl Params for TtSearchParams {
    fn resolve(self, _: &Registry) -> Result<Self, ParamError> {
        self.search_config()?;
        Ok(self)
    }
}

/// `x >= 1`.
pub fn positive(field: &str, x: usize) -> Result<(), ParamError> {
    if x == 0 {
        return Err(ParamError::field(field, "must be at least 1"));
    }
    Ok(())
}

/// A discount in `(0, 1]`.
pub fn check_discount(g: f64) -> Result<(), ParamError> {
    if !(g > 0.0 && g <= 1.0) {
        return Err(ParamError::field(
            "discount",
            format!("{g} is not in (0, 1]"),
        ));
    }
    Ok(())
}

/// A finite number `>= 0`.
pub fn non_negative(field: &str, x: f64) -> Result<(), ParamError> {
    if !(x.is_finite() && x >= 0.0) {
        return Err(ParamError::field(
            field,
            format!("{x} must be finite and >= 0"),
        ));
    }
    Ok(())
}

/// The top-k filter of `field`, if set.
pub fn top_k(field: &str, k: Option<usize>) -> Result<Option<TopK>, ParamError> {
    k.map(|k| TopK::new(k).ok_or_else(|| ParamError::field(field, "top-k must be at least 1")))
        .transpose()
}

/// TT's cdf filter of `field`, if set.
pub fn cdf(field: &str, c: Option<f64>) -> Result<Option<Cdf>, ParamError> {
    c.map(|c| Cdf::new(c).ok_or_else(|| ParamError::field(field, format!("{c} is not in [0, 1]"))))
        .transpose()
}

/// Deserializes a number, or the string `"none"` as `None`.
pub fn none_or<'de, D: Deserializer<'de>, T: serde::de::DeserializeOwned>(
    d: D,
) -> Result<Option<T>, D::Error> {
    match toml::Value::deserialize(d)? {
        toml::Value::String(w) if w.eq_ignore_ascii_case("none") => Ok(None),
        toml::Value::String(w) => Err(serde::de::Error::custom(format!(
            "expected a number or \"none\", found {w:?}"
        ))),
        other => other
            .try_into()
            .map(Some)
            .map_err(|e: toml::de::Error| serde::de::Error::custom(e.message().trim())),
    }
}

/// Serializes `None` as the string `"none"`, the spelling [`none_or`] reads.
pub fn none_word<S: Serializer, T: Serialize>(v: &Option<T>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(x) => x.serialize(s),
        None => s.serialize_str("none"),
    }
}
