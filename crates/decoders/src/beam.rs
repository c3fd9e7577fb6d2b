//! `beam`: TT's `beam_plan`. Score = discounted return estimate under the raw softmax, prune =
//! the top `beam_width`, plan = the best beam.

use crate::config::TtSearchParams;
use crate::decoder::{top_k_indices, Candidates, Decoder, SearchConfig};
use crate::diagnostics::StepDiagnostics;
use crate::params::ParamError;
use crate::{DecodeError, PlanRng};

/// TT's beam search.
#[derive(Debug, Clone)]
pub struct BeamSearch {
    config: SearchConfig,
}

impl BeamSearch {
    /// Beam search with TT's search parameters; `Err` names a field out of range.
    pub fn new(params: &TtSearchParams) -> Result<Self, ParamError> {
        Ok(Self {
            config: params.search_config()?,
        })
    }
}

impl Decoder for BeamSearch {
    fn name(&self) -> &'static str {
        "beam"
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
        _: &Candidates<'_>,
        scores: &[f64],
        _: &mut PlanRng,
        _: &mut StepDiagnostics,
    ) -> Result<Vec<usize>, DecodeError> {
        Ok(top_k_indices(scores, self.config.beam_width))
    }
}
