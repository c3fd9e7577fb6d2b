//! TT's search parameters (shared by the tree decoders), the checks of the fields decoders
//! share, and the `"none"` spelling of optional numbers (TOML has no null).

use crate::filter_params::{build_chain, canonical, FilterSpec, Shorthand};
use crate::filters::{Cdf, TopK};
use crate::params::{fields, read, ParamError, Params};
use crate::{Registry, SearchConfig};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// TT's `beam_plan` parameters. Defaults are TT's locomotion defaults (horizon 15, beam 128,
/// n_expand 2, k_obs 1, k_act none, cdf_obs none, cdf_act 0.6, context 5, discount 0.99).
///
/// Optional filters are disabled in TOML with the string `"none"` (TOML has no null), e.g.
/// `cdf_act = "none"` for walker2d-medium-replay. `k_act`/`cdf_act` and `k_obs`/`cdf_obs` are
/// TT's shorthand for a chain; `action_filters` / `observation_filters` give any chain in order
/// instead ([`crate::filter_params`]), and a chain TT's shorthand expresses resolves to it.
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
    /// The action tokens' filter chain, in order, where `k_act` / `cdf_act` cannot say it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub action_filters: Option<Vec<FilterSpec>>,
    /// The observation tokens' filter chain, where `k_obs` / `cdf_obs` cannot say it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub observation_filters: Option<Vec<FilterSpec>>,
}

/// Each chain key with the shorthand keys it replaces.
pub(crate) const CHAINS: [(&str, [&str; 2]); 2] = [
    ("action_filters", ["k_act", "cdf_act"]),
    ("observation_filters", ["k_obs", "cdf_obs"]),
];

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
            action_filters: None,
            observation_filters: None,
        }
    }
}

impl TtSearchParams {
    /// Every key the table may hold.
    pub fn field_names() -> Vec<String> {
        let mut names = fields::<Self>();
        names.extend(CHAINS.iter().map(|(chain, _)| chain.to_string()));
        names
    }

    /// Reads the parameters from `table` (`also`: the other keys a combined table may hold,
    /// listed when a key is unknown). A chain and a shorthand of the same token kind given
    /// together are refused: which one holds would be a guess.
    pub fn read_table(table: &toml::Table, also: &[String]) -> Result<Self, ParamError> {
        let mut p: Self = read(table, &Self::field_names(), also)?;
        for (chain, shorthand) in CHAINS {
            if !table.contains_key(chain) {
                continue;
            }
            let set = shorthand.iter().find(|k| {
                table
                    .get(**k)
                    .is_some_and(|v| v.as_str().is_none_or(|w| !w.eq_ignore_ascii_case("none")))
            });
            if let Some(k) = set {
                return Err(ParamError::field(
                    *k,
                    format!(
                        "give either `{chain}` or TT's shorthand `{}` / `{}`, not both",
                        shorthand[0], shorthand[1]
                    ),
                ));
            }
            if chain == "action_filters" {
                (p.k_act, p.cdf_act) = (None, None);
            } else {
                (p.k_obs, p.cdf_obs) = (None, None);
            }
        }
        Ok(p)
    }

    /// The action and observation chains as filter lists, checked.
    fn chain_specs(&self) -> Result<[Vec<FilterSpec>; 2], ParamError> {
        let specs = |chain: &Option<Vec<FilterSpec>>, k, cdf_v, names: [&str; 2]| match chain {
            Some(c) => Ok(c.clone()),
            None => {
                top_k(names[0], k)?;
                cdf(names[1], cdf_v)?;
                Ok(Shorthand { k, cdf: cdf_v }.specs())
            }
        };
        Ok([
            specs(&self.action_filters, self.k_act, self.cdf_act, CHAINS[0].1)?,
            specs(
                &self.observation_filters,
                self.k_obs,
                self.cdf_obs,
                CHAINS[1].1,
            )?,
        ])
    }

    /// The one resolved form of the filters: TT's shorthand where it expresses the chain, the
    /// chain otherwise.
    fn canonical_filters(mut self) -> Result<Self, ParamError> {
        let [actions, observations] = self.chain_specs()?;
        build_chain(CHAINS[0].0, &actions)?;
        build_chain(CHAINS[1].0, &observations)?;
        let (a, a_chain) = canonical(&actions);
        let (o, o_chain) = canonical(&observations);
        (self.k_act, self.cdf_act, self.action_filters) = (a.k, a.cdf, a_chain);
        (self.k_obs, self.cdf_obs, self.observation_filters) = (o.k, o.cdf, o_chain);
        Ok(self)
    }

    /// The [`SearchConfig`] with TT's filter chains; `Err` names the first field out of range.
    pub fn search_config(&self) -> Result<SearchConfig, ParamError> {
        positive("horizon", self.horizon)?;
        positive("beam_width", self.beam_width)?;
        positive("n_expand", self.n_expand)?;
        positive("max_context_transitions", self.max_context_transitions)?;
        check_discount(self.discount)?;
        // A shorthand's range errors name the shorthand's key, a chain's its element.
        let [actions, observations] = self.chain_specs()?;
        Ok(SearchConfig {
            horizon: self.horizon,
            beam_width: self.beam_width,
            n_expand: self.n_expand,
            max_context_transitions: self.max_context_transitions,
            discount: self.discount,
            action_filters: build_chain(CHAINS[0].0, &actions)?,
            observation_filters: build_chain(CHAINS[1].0, &observations)?,
        })
    }
}

impl Params for TtSearchParams {
    fn from_table(table: &toml::Table) -> Result<Self, ParamError> {
        Self::read_table(table, &[])
    }

    fn resolve(self, _: &Registry) -> Result<Self, ParamError> {
        let resolved = self.canonical_filters()?;
        resolved.search_config()?;
        Ok(resolved)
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
