//! The shared search loop (paper Alg. 1 with TT's `beam_plan` mechanics) that runs any
//! [`Decoder`].
//!
//! One planning step `t` of [`run`] is four phases, each a method of [`Search`]:
//! [`expand`](Search::expand) (the decoder picks parents, the model reorders),
//! [`sample_transition`](Search::sample_transition) (action tokens through the decoder's filter
//! chain, greedy reward and value tokens, their moments and raw-softmax log-probabilities),
//! [`score_and_prune`](Search::score_and_prune) (the decoder's hooks, checked) and, except at the
//! last step, [`advance`](Search::advance) (value tokens of the kept beams, then their next
//! observation). The last step ends in [`finish`](Search::finish), which asks the decoder to
//! select the plan.

use crate::decoder::{Candidates, Decoder, FinalBeams, Plan, SearchConfig};
use crate::diagnostics::{PlanDiagnostics, StepDiagnostics, Timings};
use crate::filters::{FilterChain, TokenSampler};
use crate::moments::ValueHeads;
use crate::{DecodeError, PlanRng};
use ndarray::{Array2, Axis};
use std::collections::HashSet;
use std::time::{Duration, Instant};
use tt_model::{Layout, Logits, ModelError, SequenceModel, Token};

/// Times model calls and tags their errors with the step and phase.
struct Timed<'m> {
    model: &'m mut dyn SequenceModel,
    time: Duration,
}

impl Timed<'_> {
    fn call<T>(
        &mut self,
        step: usize,
        phase: &'static str,
        f: impl FnOnce(&mut dyn SequenceModel) -> Result<T, ModelError>,
    ) -> Result<T, DecodeError> {
        let start = Instant::now();
        let out = f(&mut *self.model);
        self.time += start.elapsed();
        out.map_err(|source| DecodeError::Model {
            step,
            phase,
            source,
        })
    }
}

/// Tokens sampled for one row each, with their raw-softmax log-probabilities.
#[derive(Debug, Default)]
struct Sampled {
    tokens: Vec<Token>,
    log_probs: Vec<f64>,
    /// A row's exponentials, reused.
    scratch: Vec<f64>,
}

/// Samples one token per row of `logits` through `chain` into `out`, with the token's
/// log-probability under the row's raw softmax (before any filter).
fn sample_rows(
    sampler: &mut TokenSampler,
    logits: &Logits,
    chain: &FilterChain,
    rng: &mut PlanRng,
    out: &mut Sampled,
    (step, phase): (usize, &'static str),
) -> Result<(), DecodeError> {
    out.tokens.clear();
    out.log_probs.clear();
    let logits = logits.as_standard_layout();
    for (row, l) in logits.outer_iter().enumerate() {
        let l = row_slice(&l)?;
        // The stop token is not a bin: sampling is conditioned on a real bin (TT would sample
        // it with the model's, normally negligible, probability and then fail to reconstruct).
        let stop = l.len() - 1;
        let token = sampler
            .sample(l, chain, Some(stop), rng)
            .ok_or(DecodeError::EmptyDistribution { step, phase, row })?;
        out.tokens.push(token as Token);
        out.log_probs.push(raw_log_prob(l, token, &mut out.scratch));
    }
    Ok(())
}

/// `log softmax(row)[token]` over the whole row (stop column included), in `f64`; `scratch`
/// holds the exponentials.
pub(crate) fn raw_log_prob(row: &[f32], token: usize, scratch: &mut Vec<f64>) -> f64 {
    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    scratch.clear();
    scratch.extend(row.iter().map(|x| f64::from(*x) - max));
    crate::exp::exp_in_place(scratch);
    let sum: f64 = scratch.iter().sum();
    f64::from(row[token]) - max - sum.ln()
}

fn row_slice<'a>(row: &'a ndarray::ArrayView1<'_, f32>) -> Result<&'a [f32], DecodeError> {
    row.as_slice().ok_or(DecodeError::Contract {
        decoder: "search",
        reason: "logits row not contiguous".into(),
    })
}

fn check_prefix(prefix: &[Token], k: usize, d: usize, v: usize) -> Result<(), DecodeError> {
    if prefix.len() < k || !(prefix.len() - k).is_multiple_of(d) {
        return Err(DecodeError::InvalidPrefix(format!(
            "length {} is not (context transitions) * {d} + {k} (observation)",
            prefix.len()
        )));
    }
    if let Some(i) = prefix.iter().position(|t| *t as usize >= v) {
        return Err(DecodeError::InvalidPrefix(format!(
            "token {i} is {}, outside the bins 0..{v}",
            prefix[i]
        )));
    }
    Ok(())
}

fn check_config(name: &'static str, c: &SearchConfig) -> Result<(), DecodeError> {
    let bad = |reason: &str| {
        Err(DecodeError::Contract {
            decoder: name,
            reason: reason.into(),
        })
    };
    if c.horizon == 0 || c.beam_width == 0 || c.n_expand == 0 || c.max_context_transitions == 0 {
        return bad("horizon, beam_width, n_expand and max_context_transitions must be positive");
    }
    if !(c.discount.is_finite() && c.discount > 0.0) {
        return bad("discount must be finite and positive");
    }
    Ok(())
}

/// Runs `decoder` from `prefix` (context transitions followed by the current observation).
pub(crate) fn run<D: Decoder + ?Sized>(
    decoder: &mut D,
    model: &mut dyn SequenceModel,
    heads: &ValueHeads,
    prefix: &[Token],
    rng: &mut PlanRng,
) -> Result<(Plan, PlanDiagnostics), DecodeError> {
    let start = Instant::now();
    let layout = model.layout();
    check_prefix(
        prefix,
        layout.observation_dim,
        layout.transition_dim(),
        layout.vocab_size,
    )?;
    if heads.vocab_size() != layout.vocab_size {
        return Err(DecodeError::InvalidInput(format!(
            "value heads have {} bins, the model {}",
            heads.vocab_size(),
            layout.vocab_size
        )));
    }
    let name = decoder.name();
    let cfg = decoder.config().clone();
    check_config(name, &cfg)?;
    let mut search = Search::begin(decoder, model, prefix, cfg)?;
    for t in 0..search.cfg.horizon {
        search.expand(decoder, t)?;
        search.sample_transition(decoder, heads, rng, t)?;
        let (diag, kept, scores) = search.score_and_prune(decoder, rng, t)?;
        if t + 1 == search.cfg.horizon {
            return search.finish(decoder, diag, kept, scores, start);
        }
        search.advance(diag, kept, rng, t)?;
    }
    unreachable!("the loop returns at its last step (horizon >= 1 is checked)")
}

/// The state of one plan between its phases: the beams' moments and log-probabilities, the
/// tokens of the step being scored, and where the time went.
struct Search<'m> {
    model: Timed<'m>,
    cfg: SearchConfig,
    layout: Layout,
    decoder: &'static str,
    prefix_len: usize,
    discounts: Vec<f64>,
    greedy: FilterChain,
    sampler: TokenSampler,
    /// The logits every current model row ends with.
    logits: Logits,
    /// Beams before the expansion (`beam_width` copies of the prefix at `t = 0`, all held by
    /// model row 0 until the first expansion).
    beams: usize,
    first: bool,
    /// Per row, `[E[r_0], ..., E[R_t], 0...]` and the variances alike: shape `[rows, H + 1]`.
    means: Array2<f64>,
    variances: Array2<f64>,
    /// Per row, the log-probability of its whole generated sequence so far.
    sequence_log_probs: Vec<f64>,
    /// Per beam, the log-probabilities of the `K` observation tokens sampled after the last
    /// prune (empty at `t = 0`).
    observation_log_probs: Vec<f64>,
    parents: Vec<usize>,
    sampled: Sampled,
    values: Sampled,
    new_tokens: Vec<Token>,
    new_log_probs: Vec<f64>,
    returns: Vec<f64>,
    scoring: Duration,
    solver: f64,
    diagnostics: PlanDiagnostics,
}

impl<'m> Search<'m> {
    /// Runs the model over the prefix and lets the decoder reset its per-plan state.
    fn begin<D: Decoder + ?Sized>(
        decoder: &mut D,
        model: &'m mut dyn SequenceModel,
        prefix: &[Token],
        cfg: SearchConfig,
    ) -> Result<Self, DecodeError> {
        let layout = model.layout();
        let mut model = Timed {
            model,
            time: Duration::ZERO,
        };
        let max_window = cfg.max_context_transitions * layout.transition_dim() - 1;
        let logits = model.call(0, "begin", |mm| mm.begin(prefix, 1, max_window))?;
        let (beams, h) = (cfg.beam_width, cfg.horizon);
        decoder.begin(beams)?;
        Ok(Search {
            model,
            layout,
            decoder: decoder.name(),
            prefix_len: prefix.len(),
            discounts: (0..=h).map(|i| cfg.discount.powi(i as i32)).collect(),
            greedy: FilterChain::greedy(),
            sampler: TokenSampler::new(),
            logits,
            beams,
            first: true,
            means: Array2::zeros((beams, h + 1)),
            variances: Array2::zeros((beams, h + 1)),
            sequence_log_probs: vec![0.0; beams],
            observation_log_probs: Vec::new(),
            parents: Vec::new(),
            sampled: Sampled::default(),
            values: Sampled::default(),
            new_tokens: Vec::new(),
            new_log_probs: Vec::new(),
            returns: Vec::new(),
            scoring: Duration::ZERO,
            solver: 0.0,
            diagnostics: PlanDiagnostics {
                decoder: decoder.name().to_string(),
                ..Default::default()
            },
            cfg,
        })
    }

    fn contract(&self, reason: String) -> DecodeError {
        DecodeError::Contract {
            decoder: self.decoder,
            reason,
        }
    }

    /// The decoder picks each candidate's parent beam; the model rows, moments and
    /// log-probabilities follow.
    fn expand<D: Decoder + ?Sized>(
        &mut self,
        decoder: &mut D,
        t: usize,
    ) -> Result<(), DecodeError> {
        decoder.expand(self.beams, &mut self.parents);
        let beams = self.beams;
        if self.parents.is_empty() || self.parents.iter().any(|p| *p >= beams) {
            return Err(self.contract(format!(
                "expand returned parents outside 0..{beams} (or none)"
            )));
        }
        let n = self.parents.len();
        let rows: Vec<usize> = if self.first {
            vec![0; n]
        } else {
            self.parents.clone()
        };
        self.first = false;
        self.model.call(t, "reorder", |mm| mm.reorder(&rows))?;
        self.logits = self.logits.select(Axis(0), &rows);
        self.means = self.means.select(Axis(0), &self.parents);
        self.variances = self.variances.select(Axis(0), &self.parents);
        self.sequence_log_probs = self
            .parents
            .iter()
            .map(|p| self.sequence_log_probs[*p])
            .collect();
        Ok(())
    }

    /// Samples the action tokens through the decoder's chain, then greedy reward and value
    /// tokens, with the reward and value moments under the decoder's temperatures; the value
    /// tokens are held back (appended after pruning, TT's `step_and_reorder`).
    fn sample_transition<D: Decoder + ?Sized>(
        &mut self,
        decoder: &D,
        heads: &ValueHeads,
        rng: &mut PlanRng,
        t: usize,
    ) -> Result<(), DecodeError> {
        let (temp_r, temp_v) = decoder.moment_temperatures(heads);
        let (k, m) = (self.layout.observation_dim, self.layout.action_dim);
        let n = self.parents.len();
        let new_len = if t > 0 { k } else { 0 } + m + 2;
        self.new_log_probs.clear();
        self.new_log_probs.resize(n * new_len, 0.0);
        if t > 0 {
            for (c, p) in self.parents.iter().enumerate() {
                self.new_log_probs[c * new_len..c * new_len + k]
                    .copy_from_slice(&self.observation_log_probs[p * k..(p + 1) * k]);
            }
        }
        let mut at = if t > 0 { k } else { 0 };
        for _ in 0..m {
            sample_rows(
                &mut self.sampler,
                &self.logits,
                &self.cfg.action_filters,
                rng,
                &mut self.sampled,
                (t, "action"),
            )?;
            self.record_log_probs(at, new_len);
            let tokens = &self.sampled.tokens;
            self.logits = self.model.call(t, "action", |mm| mm.step(tokens))?;
            at += 1;
        }
        for (c, row) in self.logits.as_standard_layout().outer_iter().enumerate() {
            let mo = heads.reward(row_slice(&row)?, temp_r);
            self.means[[c, t]] = mo.mean;
            self.variances[[c, t]] = mo.variance;
        }
        sample_rows(
            &mut self.sampler,
            &self.logits,
            &self.greedy,
            rng,
            &mut self.sampled,
            (t, "reward"),
        )?;
        self.record_log_probs(at, new_len);
        let tokens = &self.sampled.tokens;
        self.logits = self.model.call(t, "reward", |mm| mm.step(tokens))?;
        for (c, row) in self.logits.as_standard_layout().outer_iter().enumerate() {
            let mo = heads.value(row_slice(&row)?, temp_v);
            self.means[[c, t + 1]] = mo.mean;
            self.variances[[c, t + 1]] = mo.variance;
        }
        sample_rows(
            &mut self.sampler,
            &self.logits,
            &self.greedy,
            rng,
            &mut self.values,
            (t, "value"),
        )?;
        for (c, lp) in self.values.log_probs.iter().enumerate() {
            self.new_log_probs[c * new_len + at + 1] = *lp;
            self.sequence_log_probs[c] += lp;
        }
        let discounts = &self.discounts;
        self.returns.clear();
        self.returns.extend(
            self.means
                .outer_iter()
                .map(|r| r.iter().zip(discounts).map(|(x, g)| x * g).sum::<f64>()),
        );
        self.new_tokens.clear();
        for (c, value) in self.values.tokens.iter().enumerate() {
            let hist = self.model.model.history(c);
            self.new_tokens
                .extend_from_slice(&hist[hist.len() + 1 - new_len..]);
            self.new_tokens.push(*value);
        }
        Ok(())
    }

    /// Writes the last sampled tokens' log-probabilities at offset `at` of each candidate's
    /// block and adds them to the sequences'.
    fn record_log_probs(&mut self, at: usize, new_len: usize) {
        for (c, lp) in self.sampled.log_probs.iter().enumerate() {
            self.new_log_probs[c * new_len + at] = *lp;
            self.sequence_log_probs[c] += lp;
        }
    }

    fn candidates(&self, t: usize) -> Candidates<'_> {
        let n = self.parents.len();
        Candidates {
            step: t,
            config: &self.cfg,
            layout: self.layout,
            parents: &self.parents,
            beams: self.beams,
            returns: &self.returns,
            means: self.means.view(),
            variances: self.variances.view(),
            discounts: &self.discounts,
            new_tokens: &self.new_tokens,
            new_log_probs: &self.new_log_probs,
            sequence_log_probs: &self.sequence_log_probs,
            new_len: self.new_tokens.len() / n,
        }
    }

    /// The decoder's score and prune hooks, with their results checked; returns the step's
    /// diagnostics, the kept candidates and the scores.
    fn score_and_prune<D: Decoder + ?Sized>(
        &mut self,
        decoder: &mut D,
        rng: &mut PlanRng,
        t: usize,
    ) -> Result<(StepDiagnostics, Vec<usize>, Vec<f64>), DecodeError> {
        let n = self.parents.len();
        let candidates = self.candidates(t);
        let mut diag = StepDiagnostics {
            step: t,
            ..Default::default()
        };
        let score_start = Instant::now();
        let scores = decoder.score(&candidates, rng, &mut diag)?;
        if scores.len() != n {
            return Err(self.contract(format!(
                "score returned {} values for {n} candidates",
                scores.len()
            )));
        }
        if let Some(c) = scores.iter().position(|s| !s.is_finite()) {
            return Err(DecodeError::NonFiniteScore {
                step: t,
                candidate: c,
                score: scores[c],
            });
        }
        diag.scores = scores.clone();
        let kept = decoder.prune(&candidates, &scores, rng, &mut diag)?;
        self.scoring += score_start
            .elapsed()
            .saturating_sub(Duration::from_secs_f64(diag.solver_time));
        self.solver += diag.solver_time;
        if kept.is_empty() || kept.iter().any(|c| *c >= n) {
            return Err(self.contract(format!("prune kept indices outside 0..{n} (or none)")));
        }
        let distinct: HashSet<usize> = kept.iter().copied().collect();
        let sequences: HashSet<(&[Token], Token)> = distinct
            .iter()
            .map(|c| {
                (
                    &self.model.model.history(*c)[self.prefix_len..],
                    self.values.tokens[*c],
                )
            })
            .collect();
        diag.distinct_candidates = distinct.len();
        diag.effective_beam_width = sequences.len();
        diag.returns = self.returns.clone();
        Ok((diag, kept, scores))
    }

    /// The last step: the decoder selects the final beam whose last `H` transitions are the
    /// plan.
    fn finish<D: Decoder + ?Sized>(
        mut self,
        decoder: &D,
        mut diag: StepDiagnostics,
        kept: Vec<usize>,
        scores: Vec<f64>,
        start: Instant,
    ) -> Result<(Plan, PlanDiagnostics), DecodeError> {
        let chosen = decoder.select(&FinalBeams {
            candidates: self.candidates(self.cfg.horizon - 1),
            kept: &kept,
            scores: &scores,
        });
        let c = *kept.get(chosen).ok_or_else(|| {
            self.contract(format!("select chose beam {chosen} of {}", kept.len()))
        })?;
        let window = self.cfg.horizon * self.layout.transition_dim();
        let hist = self.model.model.history(c);
        let mut tokens = hist[hist.len() + 1 - window..].to_vec();
        tokens.push(self.values.tokens[c]);
        let plan = Plan {
            tokens,
            value: self.returns[c],
            log_prob: self.sequence_log_probs[c],
        };
        diag.kept = kept;
        self.diagnostics.steps.push(diag);
        self.diagnostics.chosen_beam = chosen;
        let total = start.elapsed().as_secs_f64();
        let (mt, st) = (self.model.time.as_secs_f64(), self.scoring.as_secs_f64());
        self.diagnostics.timings = Timings {
            model: mt,
            scoring: st,
            solver: self.solver,
            other: (total - mt - st - self.solver).max(0.0),
            total,
        };
        Ok((plan, self.diagnostics))
    }

    /// Appends the kept beams' value tokens (the model computes only those rows), then samples
    /// their next observation through the observation chain.
    fn advance(
        &mut self,
        diag: StepDiagnostics,
        kept: Vec<usize>,
        rng: &mut PlanRng,
        t: usize,
    ) -> Result<(), DecodeError> {
        let values = &self.values.tokens;
        self.logits = self
            .model
            .call(t, "value", |mm| mm.step_and_reorder(values, &kept))?;
        self.means = self.means.select(Axis(0), &kept);
        self.variances = self.variances.select(Axis(0), &kept);
        self.sequence_log_probs = kept.iter().map(|c| self.sequence_log_probs[*c]).collect();
        self.beams = kept.len();
        self.diagnostics
            .steps
            .push(StepDiagnostics { kept, ..diag });
        let k = self.layout.observation_dim;
        self.observation_log_probs.clear();
        self.observation_log_probs.resize(self.beams * k, 0.0);
        for i in 0..k {
            sample_rows(
                &mut self.sampler,
                &self.logits,
                &self.cfg.observation_filters,
                rng,
                &mut self.sampled,
                (t, "observation"),
            )?;
            for (b, lp) in self.sampled.log_probs.iter().enumerate() {
                self.observation_log_probs[b * k + i] = *lp;
                self.sequence_log_probs[b] += lp;
            }
            let tokens = &self.sampled.tokens;
            self.logits = self.model.call(t, "observation", |mm| mm.step(tokens))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::raw_log_prob;

    #[test]
    fn raw_log_probs_are_a_log_softmax() {
        // Compared against the closed form: logits (0, ln 3) give softmax (1/4, 3/4).
        let row = [0.0f32, 3.0f32.ln()];
        let s = &mut Vec::new();
        assert!((raw_log_prob(&row, 0, s) - 0.25f64.ln()).abs() < 1e-6);
        assert!((raw_log_prob(&row, 1, s) - 0.75f64.ln()).abs() < 1e-6);
    }
}
