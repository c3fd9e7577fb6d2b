//! `diverse_beam`: diverse beam search (Vijayakumar et al. 2018) on TT's return score. The
//! beams are split into `groups` equal groups decoded in order at each step; a candidate of
//! group `g` is penalised by `diversity` times the number of times earlier groups chose the
//! same token at the same action dimension at this step (Hamming diversity on the action
//! tokens). With one group it is exactly beam search.

use crate::config::{non_negative, none_or, none_word, TtSearchParams};
use crate::decoder::{Candidates, Decoder, SearchConfig};
use crate::diagnostics::StepDiagnostics;
use crate::params::{Extension, ParamError};
use crate::{DecodeError, PlanRng, Registry};
use serde::{Deserialize, Serialize};

/// The parameters diverse beam search adds to TT's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DiverseParams {
    /// Number of groups `G`; `"none"` (default) means one group per beam, which the authors
    /// report works best. Must divide `beam_width`.
    #[serde(deserialize_with = "none_or", serialize_with = "none_word")]
    pub groups: Option<usize>,
    /// Penalty `lambda` per repeated action token (the authors use 0.2 to 0.8).
    pub diversity: f64,
}

impl Default for DiverseParams {
    fn default() -> Self {
        Self {
            groups: None,
            diversity: 0.5,
        }
    }
}

impl DiverseParams {
    /// The number of groups with `beam_width` beams; `Err` when it does not divide them.
    fn groups(&self, beam_width: usize) -> Result<usize, ParamError> {
        let groups = self.groups.unwrap_or(beam_width);
        if groups == 0 || !beam_width.is_multiple_of(groups) {
            return Err(ParamError::field(
                "groups",
                format!("{groups} does not divide beam_width {beam_width}"),
            ));
        }
        Ok(groups)
    }
}

impl Extension for DiverseParams {
    fn resolve(self, search: &TtSearchParams, _: &Registry) -> Result<Self, ParamError> {
        self.groups(search.beam_width)?;
        non_negative("diversity", self.diversity)?;
        Ok(self)
    }
}

/// Diverse beam search.
#[derive(Debug, Clone)]
pub struct DiverseBeam {
    config: SearchConfig,
    groups: usize,
    diversity: f64,
    counts: Vec<u32>,
}

impl DiverseBeam {
    /// Diverse beam search; `Err` names a field out of range.
    pub fn new(search: &TtSearchParams, params: &DiverseParams) -> Result<Self, ParamError> {
        let config = search.search_config()?;
        let groups = params.groups(config.beam_width)?;
        non_negative("diversity", params.diversity)?;
        Ok(Self {
            config,
            groups,
            diversity: params.diversity,
            counts: Vec::new(),
        })
    }
}

impl Decoder for DiverseBeam {
    fn name(&self) -> &'static str {
        "diverse_beam"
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

    fn prune(
        &mut self,
        c: &Candidates<'_>,
        scores: &[f64],
        _: &mut PlanRng,
        diag: &mut StepDiagnostics,
    ) -> Result<Vec<usize>, DecodeError> {
        let v = c.layout.vocab_size + 1;
        let m = c.layout.action_dim;
        let per_group = (self.config.beam_width / self.groups).max(1);
        self.counts.clear();
        self.counts.resize(m * v, 0);
        let mut adjusted = scores.to_vec();
        let mut kept = Vec::with_capacity(self.config.beam_width);
        let mut members: Vec<usize> = Vec::new();
        for g in 0..self.groups {
            members.clear();
            members.extend((0..c.len()).filter(|&i| c.parents[i] * self.groups / c.beams == g));
            for &i in &members {
                let repeats: u32 = c
                    .actions_of(i)
                    .iter()
                    .enumerate()
                    .map(|(j, a)| self.counts[j * v + *a as usize])
                    .sum();
                adjusted[i] = scores[i] - self.diversity * f64::from(repeats);
            }
            members.sort_by(|a, b| adjusted[*b].total_cmp(&adjusted[*a]).then(a.cmp(b)));
            for &i in members.iter().take(per_group) {
                for (j, a) in c.actions_of(i).iter().enumerate() {
                    self.counts[j * v + *a as usize] += 1;
                }
                kept.push(i);
            }
        }
        diag.scores = adjusted;
        Ok(kept)
    }
}
