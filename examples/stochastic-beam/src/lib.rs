//! Stochastic beam search (Kool, Hoogeboom & Welling, ICML 2019, "Stochastic Beams and Where to
//! Find Them: The Gumbel-Top-k Trick for Sampling Sequences Without Replacement") as a decoder
//! of the `pbs` framework, registered under the kind [`KIND`] (`stochastic_beam`) in this crate,
//! with no change to the framework.
//!
//! Every beam carries its perturbed log-probability `G` (0 for the initial beams). At each
//! planning step, the candidates of one parent that are the same child (same parent, same
//! [`Candidates::new_tokens_of`]) count once. Each distinct child `c` with log-probability
//! `phi_c` ([`Candidates::sequence_log_probs`]) draws `G~_c = phi_c + Gumbel(0, 1)`; with `Z`
//! the largest `G~` among its parent's children and `T` the parent's `G`, its score is the
//! Gumbel conditioned on the maximum being `T` ([`conditioned_gumbel`]). The prune keeps the
//! `beam_width` distinct children with the largest `G` (fewer when there are fewer), so no two
//! kept beams are the same sequence, and their `G` become the next step's `T`. The executed plan
//! is the final beam with the highest return estimate (the default `select`).
//!
//! TT's search loop does not enumerate a beam's children: it samples `n_expand` action sequences
//! per beam through the action filters (TT's `cdf_act` by default) and appends greedy reward and
//! value tokens. This is therefore stochastic beam search over the **sampled** children: exactly
//! Gumbel-top-k sampling without replacement (of sequences, with probability proportional to
//! `exp(phi)`) when the sampled children of every expanded beam cover all its children, and
//! otherwise the same procedure restricted to the children that were sampled.
//!
//! The Gumbel noise is drawn in [`Decoder::score`] from the plan's [`PlanRng`], so a fixed seed
//! gives a fixed plan.

use std::collections::HashSet;

use decoders::{
    Candidates, DecodeError, Decoder, Extension, ParamError, PlanRng, Registry, RegistryError,
    SearchConfig, StepDiagnostics, Token, WithSearch,
};
use rand::distr::Open01;
use rand::RngExt;
use serde::{Deserialize, Serialize};

/// The kind name configs give this decoder (`kind = "stochastic_beam"`).
pub const KIND: &str = "stochastic_beam";

/// The score of a candidate that repeats an earlier candidate of the same parent: finite (the
/// loop refuses non-finite scores) and far below any perturbed log-probability. The prune
/// excludes such candidates by their flag, not by this value.
pub const DUPLICATE_SCORE: f64 = -1.0e300;

/// The parameters stochastic beam search adds to TT's search parameters: none. The typed,
/// empty struct makes `WithSearch<SbsParams>` refuse any field that is not one of TT's, naming
/// it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SbsParams {}

impl Extension for SbsParams {}

/// The registry of the `pbs-sbs` binary: the framework's built-in decoders and QP backends, and
/// [`KIND`].
pub fn registry() -> Result<Registry, RegistryError> {
    let mut registry = Registry::with_builtins();
    registry.register(KIND, |p: &WithSearch<SbsParams>, _| {
        Ok(Box::new(StochasticBeam::new(p)?))
    })?;
    Ok(registry)
}

/// `-ln(exp(-t) - exp(-z) + exp(-g))`: a perturbed log-probability `g` of one child, among
/// siblings whose largest is `z >= g`, after conditioning that largest value to be `t` (the
/// parent's perturbed log-probability): the truncated-Gumbel step of Kool et al. 2019.
///
/// Computed in the numerically stable form of their appendix B:
/// `v = t - g + ln(1 - exp(g - z))`, `G = t - ln(1 + exp(v))`, with `ln(1 - exp(x))` and
/// `ln(1 + exp(v))` evaluated without cancellation or overflow. `g == z` gives `t` exactly;
/// the result is never above `t`.
pub fn conditioned_gumbel(t: f64, z: f64, g: f64) -> f64 {
    let v = t - g + ln_one_minus_exp(g - z);
    t - softplus(v)
}

/// `ln(1 - exp(x))` for `x <= 0` (`-inf` at `x = 0`), accurate on both sides of `-ln 2`.
fn ln_one_minus_exp(x: f64) -> f64 {
    if x > -std::f64::consts::LN_2 {
        (-x.exp_m1()).ln()
    } else {
        (-x.exp()).ln_1p()
    }
}

/// `ln(1 + exp(v))` without overflow (`0` at `v = -inf`).
fn softplus(v: f64) -> f64 {
    v.max(0.0) + (-v.abs()).exp().ln_1p()
}

/// A standard Gumbel draw, `-ln(-ln u)` with `u` uniform on the open interval `(0, 1)` (finite).
fn gumbel(rng: &mut PlanRng) -> f64 {
    let u: f64 = rng.sample(Open01);
    -(-u.ln()).ln()
}

/// The indices of the `k` largest `scores` among the candidates flagged `distinct`, in
/// descending order of score, lower index first on ties.
pub fn top_distinct(scores: &[f64], distinct: &[bool], k: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len()).filter(|i| distinct[*i]).collect();
    idx.sort_unstable_by(|a, b| scores[*b].total_cmp(&scores[*a]).then(a.cmp(b)));
    idx.truncate(k);
    idx
}

/// The beam whose children candidate `i` is one of. The initial beams are copies of one
/// prefix, so at step 0 every candidate is a child of the same root.
fn parent_key(c: &Candidates<'_>, i: usize) -> usize {
    if c.step == 0 {
        0
    } else {
        c.parents[i]
    }
}

/// Per candidate, whether it is the first with its parent and its new tokens (a distinct
/// child); later ones are duplicates.
fn first_occurrences(c: &Candidates<'_>) -> Vec<bool> {
    let mut seen: HashSet<(usize, &[Token])> = HashSet::with_capacity(c.len());
    (0..c.len())
        .map(|i| seen.insert((parent_key(c, i), c.new_tokens_of(i))))
        .collect()
}

/// Stochastic beam search (see the crate documentation).
#[derive(Debug, Clone)]
pub struct StochasticBeam {
    config: SearchConfig,
    /// `G` of each current beam: the `T` of its children at the next step.
    beams: Vec<f64>,
    /// Per candidate of the step being scored, whether it is a distinct child.
    distinct: Vec<bool>,
}

impl StochasticBeam {
    /// From resolved parameters; `Err` names a search field out of range.
    pub fn new(p: &WithSearch<SbsParams>) -> Result<Self, ParamError> {
        Ok(Self {
            config: p.search.search_config()?,
            beams: Vec::new(),
            distinct: Vec::new(),
        })
    }

    fn contract(reason: String) -> DecodeError {
        DecodeError::Contract {
            decoder: KIND,
            reason,
        }
    }

    /// `G~` of every distinct child (`-inf` for duplicates), drawn in candidate order.
    fn perturb(&self, c: &Candidates<'_>, rng: &mut PlanRng) -> Vec<f64> {
        (0..c.len())
            .map(|i| {
                if self.distinct[i] {
                    c.sequence_log_probs[i] + gumbel(rng)
                } else {
                    f64::NEG_INFINITY
                }
            })
            .collect()
    }
}

/// Per parent, `Z`: the largest `G~` among its children.
fn parent_maxima(c: &Candidates<'_>, perturbed: &[f64]) -> Vec<f64> {
    let mut z = vec![f64::NEG_INFINITY; c.beams];
    for (i, g) in perturbed.iter().enumerate() {
        let p = parent_key(c, i);
        z[p] = z[p].max(*g);
    }
    z
}

impl Decoder for StochasticBeam {
    fn name(&self) -> &'static str {
        KIND
    }

    fn config(&self) -> &SearchConfig {
        &self.config
    }

    /// Every initial beam is the root, whose `G` is 0.
    fn begin(&mut self, beams: usize) -> Result<(), DecodeError> {
        self.beams = vec![0.0; beams];
        self.distinct.clear();
        Ok(())
    }

    /// `G` of every distinct child, [`DUPLICATE_SCORE`] for a duplicate; the Gumbel noise is
    /// drawn from the plan's generator.
    fn score(
        &mut self,
        c: &Candidates<'_>,
        rng: &mut PlanRng,
        _: &mut StepDiagnostics,
    ) -> Result<Vec<f64>, DecodeError> {
        if self.beams.len() != c.beams {
            return Err(Self::contract(format!(
                "{} candidates' parents come from {} beams, {} were kept",
                c.len(),
                c.beams,
                self.beams.len()
            )));
        }
        self.distinct = first_occurrences(c);
        let perturbed = self.perturb(c, rng);
        let z = parent_maxima(c, &perturbed);
        Ok((0..c.len())
            .map(|i| {
                let p = parent_key(c, i);
                if self.distinct[i] {
                    conditioned_gumbel(self.beams[p], z[p], perturbed[i])
                } else {
                    DUPLICATE_SCORE
                }
            })
            .collect())
    }

    /// The `beam_width` distinct children with the largest `G`; their `G` become the beams'.
    fn prune(
        &mut self,
        _: &Candidates<'_>,
        scores: &[f64],
        _: &mut PlanRng,
        _: &mut StepDiagnostics,
    ) -> Result<Vec<usize>, DecodeError> {
        if self.distinct.len() != scores.len() {
            return Err(Self::contract(format!(
                "prune of {} scores after scoring {} candidates",
                scores.len(),
                self.distinct.len()
            )));
        }
        let kept = top_distinct(scores, &self.distinct, self.config.beam_width);
        self.beams = kept.iter().map(|k| scores[*k]).collect();
        Ok(kept)
    }
}
