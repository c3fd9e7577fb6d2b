//! `diverse_beam`: diverse beam search (Vijayakumar et al. 2018) on TT's return score. The
//! beams are split into `groups` equal groups decoded in order at each step; a candidate of
//! group `g` is penalised by `diversity` times the number of times earlier groups chose the
//! same token at the same action dimension at this step (Hamming diversity on the action
//! tokens). With one group it is exactly beam search.

use crate::config::{none_or, parse_with_search, value_err};
use crate::decoder::{Candidates, Decoder, SearchConfig};
use crate::diagnostics::StepDiagnostics;
use crate::{ConfigError, DecodeError, PlanRng};
use serde::{Deserialize, Serialize};

/// The parameters diverse beam search adds to TT's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DiverseParams {
    /// Number of groups `G`; `"none"` (default) means one group per beam, which the authors
    /// report works best. Must divide `beam_width`.
    #[serde(deserialize_with = "none_or")]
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

/// The fields of [`DiverseParams`] (split off the table before TT's parameters are parsed).
pub const FIELDS: &[&str] = &["groups", "diversity"];

/// Diverse beam search.
#[derive(Debug, Clone)]
pub struct DiverseBeam {
    config: SearchConfig,
    groups: usize,
    diversity: f64,
    counts: Vec<u32>,
}

impl DiverseBeam {
    /// Diverse beam search with validated parameters.
    pub fn new(
        search: &crate::config::TtSearchParams,
        params: &DiverseParams,
    ) -> Result<Self, ConfigError> {
        let config = search.build("diverse_beam")?;
        let groups = params.groups.unwrap_or(config.beam_width);
        if groups == 0 || config.beam_width % groups != 0 {
            return Err(value_err(
                "diverse_beam",
                "groups",
                format!("{groups} does not divide beam_width {}", config.beam_width),
            ));
        }
        if !(params.diversity.is_finite() && params.diversity >= 0.0) {
            return Err(value_err(
                "diverse_beam",
                "diversity",
                "must be finite and >= 0",
            ));
        }
        Ok(Self {
            config,
            groups,
            diversity: params.diversity,
            counts: Vec::new(),
        })
    }
}

/// Registry constructor.
pub(crate) fn build(table: toml::Table) -> Result<Box<dyn Decoder>, ConfigError> {
    let (search, own) = parse_with_search::<DiverseParams>("diverse_beam", table, FIELDS)?;
    Ok(Box::new(DiverseBeam::new(&search, &own)?))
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
