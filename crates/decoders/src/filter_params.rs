//! Filter chains as TOML writes them, for every decoder alike: `action_filters` and
//! `observation_filters` are lists of one-key tables applied in order,
//!
//! ```toml
//! action_filters = [{ temperature = 0.8 }, { cdf = 0.6 }, { top_k = 40 }, { top_p = 0.9 }]
//! ```
//!
//! and TT's own spellings `k_act`, `cdf_act`, `k_obs`, `cdf_obs` are shorthand for the chain
//! TT builds from them (the cdf filter, then top-k: [`FilterChain::tt`]). A chain that TT's
//! shorthand can express resolves to the shorthand, so one configuration has one resolved form
//! (and one run id) whichever way it is written.

use serde::{Deserialize, Serialize};

use crate::filters::{Cdf, FilterChain, Temperature, TopK, TopP};
use crate::params::ParamError;

/// One logit filter of a chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum FilterSpec {
    /// Divide the logits by `T > 0` ([`Temperature`]).
    Temperature(f64),
    /// Keep the `k >= 1` largest logits ([`TopK`]).
    TopK(usize),
    /// TT's cdf filter at a threshold in `[0, 1]` ([`Cdf`]).
    Cdf(f64),
    /// Nucleus filtering at a mass in `(0, 1]` ([`TopP`]).
    TopP(f64),
}

impl FilterSpec {
    /// Appends this filter to `chain`; `Err` names `field` (the chain's element) and the range.
    fn append(self, chain: FilterChain, field: &str) -> Result<FilterChain, ParamError> {
        let bad = |reason: &str| ParamError::field(field, reason);
        Ok(match self {
            FilterSpec::Temperature(t) => {
                chain.then(Temperature::new(t).ok_or_else(|| bad("must be finite and > 0"))?)
            }
            FilterSpec::TopK(k) => {
                chain.then(TopK::new(k).ok_or_else(|| bad("must be at least 1"))?)
            }
            FilterSpec::Cdf(c) => {
                chain.then(Cdf::new(c).ok_or_else(|| bad(&format!("{c} is not in [0, 1]")))?)
            }
            FilterSpec::TopP(p) => {
                chain.then(TopP::new(p).ok_or_else(|| bad(&format!("{p} is not in (0, 1]")))?)
            }
        })
    }
}

/// The chain of `specs`, checked; errors name `field[i]`.
pub fn build_chain(field: &str, specs: &[FilterSpec]) -> Result<FilterChain, ParamError> {
    specs
        .iter()
        .enumerate()
        .try_fold(FilterChain::new(), |chain, (i, s)| {
            s.append(chain, &format!("{field}[{i}]"))
        })
}

/// TT's shorthand for one token kind: its top-k and cdf filter.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Shorthand {
    /// `k_act` / `k_obs`.
    pub k: Option<usize>,
    /// `cdf_act` / `cdf_obs`.
    pub cdf: Option<f64>,
}

impl Shorthand {
    /// TT's chain: the cdf filter, then top-k.
    pub fn specs(self) -> Vec<FilterSpec> {
        self.cdf
            .map(FilterSpec::Cdf)
            .into_iter()
            .chain(self.k.map(FilterSpec::TopK))
            .collect()
    }
}

/// The resolved form of one token kind's filters: the shorthand when it expresses the chain,
/// else no shorthand and the chain. A temperature of exactly 1 (dividing by 1 changes no
/// logit) is dropped.
pub fn canonical(specs: &[FilterSpec]) -> (Shorthand, Option<Vec<FilterSpec>>) {
    let specs: Vec<FilterSpec> = specs
        .iter()
        .copied()
        .filter(|s| *s != FilterSpec::Temperature(1.0))
        .collect();
    let short = match specs.as_slice() {
        [] => Some(Shorthand::default()),
        [FilterSpec::Cdf(c)] => Some(Shorthand {
            k: None,
            cdf: Some(*c),
        }),
        [FilterSpec::TopK(k)] => Some(Shorthand {
            k: Some(*k),
            cdf: None,
        }),
        [FilterSpec::Cdf(c), FilterSpec::TopK(k)] => Some(Shorthand {
            k: Some(*k),
            cdf: Some(*c),
        }),
        _ => None,
    };
    match short {
        Some(s) => (s, None),
        None => (Shorthand::default(), Some(specs)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tt_expressible_chains_resolve_to_the_shorthand() {
        // Compared against TT's `sample(topk, cdf)`, which applies the cdf filter first.
        let (s, chain) = canonical(&[FilterSpec::Temperature(1.0), FilterSpec::Cdf(0.6)]);
        assert_eq!((s.k, s.cdf, chain), (None, Some(0.6), None));
        let (s, chain) = canonical(&[FilterSpec::Cdf(0.6), FilterSpec::TopK(4)]);
        assert_eq!((s.k, s.cdf, chain), (Some(4), Some(0.6), None));
        assert_eq!(s.specs(), vec![FilterSpec::Cdf(0.6), FilterSpec::TopK(4)]);
    }

    #[test]
    fn other_orders_and_filters_stay_chains() {
        // Top-k before the cdf filter renormalises over fewer tokens: not TT's chain.
        let specs = [FilterSpec::TopK(4), FilterSpec::Cdf(0.6)];
        assert_eq!(
            canonical(&specs),
            (Shorthand::default(), Some(specs.to_vec()))
        );
        let specs = [FilterSpec::Temperature(0.5)];
        assert_eq!(canonical(&specs).1, Some(specs.to_vec()));
    }

    #[test]
    fn bad_filters_name_their_element() {
        let e = build_chain(
            "action_filters",
            &[FilterSpec::Cdf(0.5), FilterSpec::TopP(1.5)],
        )
        .unwrap_err();
        assert_eq!(e.field.as_deref(), Some("action_filters[1]"));
        assert!(e.reason.contains("(0, 1]"), "{e}");
    }
}
