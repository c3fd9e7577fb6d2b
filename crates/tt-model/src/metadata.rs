//! `model.json`: the metadata that travels with an exported model (see `docs/model-format.md`).

use crate::{Layout, ModelError};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;

/// The format version the exporter writes; this crate also reads [`OLDEST_FORMAT_VERSION`] and
/// everything between. Any other version is rejected rather than guessed at.
pub const FORMAT_VERSION: u32 = 4;

/// The oldest format version this crate reads: format 2 has no extend graph, and re-fills then
/// run their cached part one token at a time.
pub const OLDEST_FORMAT_VERSION: u32 = 2;

/// One graph file named by the metadata, with the checksum the exporter recorded.
#[derive(Debug, Clone, Deserialize, PartialEq, Eq)]
pub struct GraphFile {
    /// File name relative to the model directory.
    pub file: String,
    /// Hex SHA-256 of the file as exported (checked at load, so a corrupt copy is caught).
    #[serde(default)]
    pub sha256: Option<String>,
}

/// The graphs of an exported model.
#[derive(Debug, Clone, Deserialize, PartialEq, Eq)]
pub struct Graphs {
    /// The full-window forward pass.
    pub prefill: GraphFile,
    /// The one-token step against a fixed-capacity KV cache.
    pub decode: GraphFile,
    /// Several new tokens per row against a fixed-capacity KV cache (format 3 on; required
    /// there, absent in format 2).
    #[serde(default)]
    pub extend: Option<GraphFile>,
}

/// Temperatures that divide the reward and value logits when a decoder computes moments.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
pub struct Temperatures {
    /// Reward-logit temperature (1.0 = uncalibrated).
    pub reward: f64,
    /// Value-logit temperature (1.0 = uncalibrated).
    pub value: f64,
}

impl Default for Temperatures {
    fn default() -> Self {
        Self {
            reward: 1.0,
            value: 1.0,
        }
    }
}

/// Everything `model.json` says about a model. Unknown provenance fields (dataset, training) are
/// kept as raw JSON so that they can be reported without this crate having to understand them.
#[derive(Debug, Clone, Deserialize)]
pub struct ModelMetadata {
    /// Between [`OLDEST_FORMAT_VERSION`] and [`FORMAT_VERSION`].
    pub format_version: u32,
    /// Human-readable model name.
    pub name: String,
    /// Environment id the model was trained for.
    #[serde(default)]
    pub env: Option<String>,
    /// `K`.
    pub observation_dim: usize,
    /// `M`.
    pub action_dim: usize,
    /// `V`.
    pub vocab_size: usize,
    /// `D = K + M + 2` (checked).
    pub transition_dim: usize,
    /// Longest window the positional embedding covers.
    pub block_size: usize,
    /// Transformer layers `L`.
    pub n_layer: usize,
    /// Attention heads `H`.
    pub n_head: usize,
    /// Embedding width (`H * head_dim`).
    pub n_embd: usize,
    /// Discount the value targets were computed with.
    pub discount: f64,
    /// Quantile bin edges, `D` lists of `V + 1` non-decreasing values.
    pub bin_edges: Vec<Vec<f64>>,
    /// Logit temperatures for moments.
    #[serde(default)]
    pub temperature: Temperatures,
    /// Dataset provenance, as exported.
    #[serde(default)]
    pub dataset: Option<serde_json::Value>,
    /// Training provenance, as exported.
    #[serde(default)]
    pub training: Option<serde_json::Value>,
    /// The graph files.
    pub graphs: Graphs,
    /// The weights as one safetensors file keyed by TT's state_dict names (format 4 on;
    /// required there, absent before), read by the native path.
    #[serde(default)]
    pub weights: Option<GraphFile>,
    /// Any further fields, kept for provenance.
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

impl ModelMetadata {
    /// Reads and checks `path` (a `model.json`); errors name the file and the field.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|e| load_err(path, e.to_string()))?;
        Self::parse(&text, path)
    }

    /// Parses and checks metadata text; `path` is only used in error messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ModelError> {
        let meta: Self = serde_json::from_str(text).map_err(|e| load_err(path, e.to_string()))?;
        meta.check(path)?;
        Ok(meta)
    }

    /// The token layout this model uses.
    pub fn layout(&self) -> Layout {
        Layout {
            observation_dim: self.observation_dim,
            action_dim: self.action_dim,
            vocab_size: self.vocab_size,
        }
    }

    /// Per-head width `n_embd / n_head`.
    pub fn head_dim(&self) -> usize {
        self.n_embd / self.n_head
    }

    fn check(&self, path: &Path) -> Result<(), ModelError> {
        let bad = |field: &str, why: String| load_err(path, format!("field `{field}`: {why}"));
        if !(OLDEST_FORMAT_VERSION..=FORMAT_VERSION).contains(&self.format_version) {
            let dir = path.parent().unwrap_or(path).display();
            let hint = if self.format_version < OLDEST_FORMAT_VERSION {
                format!(
                    " (an older export: re-export it with \
                     `PYTHONPATH=models python -m tt.export --model {dir}`)"
                )
            } else {
                String::new()
            };
            return Err(bad(
                "format_version",
                format!(
                    "is {}, this build reads {OLDEST_FORMAT_VERSION} to {FORMAT_VERSION}{hint}",
                    self.format_version
                ),
            ));
        }
        match (self.format_version >= 3, &self.graphs.extend) {
            (true, None) => {
                return Err(bad(
                    "graphs.extend",
                    format!(
                        "is missing: format {} models have an extend graph",
                        self.format_version
                    ),
                ))
            }
            (false, Some(_)) => {
                return Err(bad(
                    "graphs.extend",
                    "is set, but format 2 has no extend graph (set format_version to 3)".into(),
                ))
            }
            _ => {}
        }
        match (self.format_version >= 4, &self.weights) {
            (true, None) => {
                return Err(bad(
                    "weights",
                    format!(
                        "is missing: format {} models have a weights file",
                        self.format_version
                    ),
                ))
            }
            (false, Some(_)) => {
                return Err(bad(
                    "weights",
                    format!(
                        "is set, but format {} has no weights file (set format_version to 4)",
                        self.format_version
                    ),
                ))
            }
            _ => {}
        }
        if self.observation_dim == 0 {
            return Err(bad("observation_dim", "must be positive".into()));
        }
        if self.vocab_size < 2 {
            return Err(bad(
                "vocab_size",
                format!("is {}, need >= 2", self.vocab_size),
            ));
        }
        let d = self.observation_dim + self.action_dim + 2;
        if self.transition_dim != d {
            return Err(bad(
                "transition_dim",
                format!(
                    "is {}, but observation_dim + action_dim + 2 = {d}",
                    self.transition_dim
                ),
            ));
        }
        if self.block_size < d {
            return Err(bad(
                "block_size",
                format!("is {}, shorter than one transition ({d})", self.block_size),
            ));
        }
        if self.n_layer == 0 {
            return Err(bad("n_layer", "must be positive".into()));
        }
        if self.n_head == 0 || self.n_embd == 0 || !self.n_embd.is_multiple_of(self.n_head) {
            return Err(bad(
                "n_embd",
                format!(
                    "{} is not a positive multiple of n_head = {}",
                    self.n_embd, self.n_head
                ),
            ));
        }
        if !(self.discount.is_finite() && self.discount > 0.0 && self.discount <= 1.0) {
            return Err(bad(
                "discount",
                format!("{} is not in (0, 1]", self.discount),
            ));
        }
        for (name, t) in [
            ("temperature.reward", self.temperature.reward),
            ("temperature.value", self.temperature.value),
        ] {
            if !(t.is_finite() && t > 0.0) {
                return Err(bad(name, format!("{t} is not a positive finite number")));
            }
        }
        if self.bin_edges.len() != d {
            return Err(bad(
                "bin_edges",
                format!(
                    "has {} lists, need one per dimension ({d})",
                    self.bin_edges.len()
                ),
            ));
        }
        for (dim, edges) in self.bin_edges.iter().enumerate() {
            let field = format!("bin_edges[{dim}]");
            if edges.len() != self.vocab_size + 1 {
                return Err(bad(
                    &field,
                    format!(
                        "has {} edges, need vocab_size + 1 = {}",
                        edges.len(),
                        self.vocab_size + 1
                    ),
                ));
            }
            if let Some(i) = edges.iter().position(|e| !e.is_finite()) {
                return Err(bad(&field, format!("edge {i} is not finite")));
            }
            if let Some(i) = edges.windows(2).position(|w| w[1] < w[0]) {
                return Err(bad(&field, format!("edges {i} and {} decrease", i + 1)));
            }
        }
        Ok(())
    }
}

pub(crate) fn load_err(path: &Path, reason: impl Into<String>) -> ModelError {
    ModelError::Load {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}
