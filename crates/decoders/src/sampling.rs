//! `sampling`: `beam_width` independent trajectories drawn by ancestral sampling of the action
//! tokens through the action filter chain (by default the raw softmax), all kept; the plan is
//! the one with the best return estimate.
//!
//! Its parameters are TT's search parameters, with the same keys as every other decoder and
//! other defaults; `n_expand` must be 1 (every sample is its own beam).

use crate::config::{TtSearchParams, CHAINS};
use crate::decoder::{Candidates, Decoder, SearchConfig};
use crate::diagnostics::StepDiagnostics;
use crate::params::{ParamError, Params};
use crate::{DecodeError, PlanRng, Registry};
use serde::{Deserialize, Serialize};

/// Parameters of the sampling decoder: TT's search parameters with these defaults: TT's
/// horizon, context and discount; `beam_width` 256 samples (the candidates beam search scores
/// per step at beam 128, n_expand 2); `n_expand` 1; plain ancestral sampling of actions
/// (`cdf_act = "none"`); greedy observations (TT's `k_obs = 1`).
///
/// Configs written before the keys were shared keep working: `samples`, `cdf`, `top_k`,
/// `temperature` and `top_p` are read as `beam_width`, `cdf_act`, `k_act` and the action chain
/// `[temperature, cdf, top_k, top_p]` they stood for, with a warning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct SamplingParams {
    /// The search parameters.
    pub search: TtSearchParams,
}

impl Default for SamplingParams {
    fn default() -> Self {
        Self {
            search: TtSearchParams {
                beam_width: 256,
                n_expand: 1,
                cdf_act: None,
                ..TtSearchParams::default()
            },
        }
    }
}

/// The keys sampling had before they were shared, and what each one is now.
const RENAMED: [(&str, &str); 3] = [
    ("samples", "beam_width"),
    ("cdf", "cdf_act"),
    ("top_k", "k_act"),
];

/// Rewrites the keys of configs written before the keys were shared; `Err` when an old key and
/// its new one are both given.
fn rewrite_old_keys(table: &toml::Table) -> Result<toml::Table, ParamError> {
    let mut t = table.clone();
    let chain_keys = ["temperature", "top_p"];
    let old: Vec<&str> = RENAMED
        .iter()
        .map(|(o, _)| *o)
        .chain(chain_keys)
        .filter(|k| t.contains_key(*k))
        .collect();
    if old.is_empty() {
        return Ok(t);
    }
    tracing::warn!(keys = ?old, "sampling: old parameter names; the shared names are beam_width, k_act, cdf_act, action_filters");
    if chain_keys.iter().any(|k| t.contains_key(*k)) {
        // The old fixed order: temperature, cdf, top-k, nucleus.
        let mut chain = Vec::new();
        for key in ["temperature", "cdf", "top_k", "top_p"] {
            let Some(v) = t.remove(key) else { continue };
            if v.as_str().is_some_and(|w| w.eq_ignore_ascii_case("none")) {
                continue;
            }
            let mut entry = toml::Table::new();
            entry.insert(key.to_string(), v);
            chain.push(toml::Value::Table(entry));
        }
        put_new(
            &mut t,
            "temperature",
            "action_filters",
            toml::Value::Array(chain),
        )?;
    }
    for (old, new) in RENAMED {
        if let Some(v) = t.remove(old) {
            put_new(&mut t, old, new, v)?;
        }
    }
    Ok(t)
}

fn put_new(t: &mut toml::Table, old: &str, new: &str, v: toml::Value) -> Result<(), ParamError> {
    if t.contains_key(new) {
        return Err(ParamError::field(
            old,
            format!("`{old}` is the old name of `{new}`; give one of them"),
        ));
    }
    t.insert(new.to_string(), v);
    Ok(())
}

impl Params for SamplingParams {
    /// Sampling's defaults laid under the table's keys (after renaming old keys); a chain the
    /// table gives replaces the default shorthand of its token kind.
    fn from_table(table: &toml::Table) -> Result<Self, ParamError> {
        let table = rewrite_old_keys(table)?;
        let mut merged = Self::default().to_table();
        for (chain, shorthand) in CHAINS {
            if table.contains_key(chain) {
                for k in shorthand {
                    merged.remove(k);
                }
            }
        }
        merged.extend(table);
        Ok(Self {
            search: TtSearchParams::read_table(&merged, &[])?,
        })
    }

    fn to_table(&self) -> toml::Table {
        self.search.to_table()
    }

    fn resolve(self, registry: &Registry) -> Result<Self, ParamError> {
        if self.search.n_expand != 1 {
            return Err(ParamError::field(
                "n_expand",
                "sampling keeps every sample as its own beam: n_expand must be 1",
            ));
        }
        Ok(Self {
            search: self.search.resolve(registry)?,
        })
    }
}

/// Independent sampling.
#[derive(Debug, Clone)]
pub struct Sampling {
    config: SearchConfig,
}

impl Sampling {
    /// The sampling decoder with validated parameters.
    pub fn new(p: &SamplingParams) -> Result<Self, ParamError> {
        Ok(Self {
            config: p.search.search_config()?,
        })
    }
}

impl Decoder for Sampling {
    fn name(&self) -> &'static str {
        "sampling"
    }

    fn config(&self) -> &SearchConfig {
        &self.config
    }

    fn score(
        &mut self,
        c: &Candidates<'_>,
        _: &mut PlanRng,
        _: &mut StepDiagnostics,
    ) -> Result<Vec<f64>, DecodeError> {
        Ok(c.returns.to_vec())
    }

    /// Keeps every trajectory: they are independent samples, not a search tree.
    fn prune(
        &mut self,
        c: &Candidates<'_>,
        _: &[f64],
        _: &mut PlanRng,
        _: &mut StepDiagnostics,
    ) -> Result<Vec<usize>, DecodeError> {
        Ok((0..c.len()).collect())
    }
}
