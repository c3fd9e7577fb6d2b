//! The shared search loop (paper Alg. 1 with TT's `beam_plan` mechanics) that runs any
//! [`Decoder`].

use crate::decoder::{Candidates, Decoder, FinalBeams, Plan};
use crate::diagnostics::{PlanDiagnostics, StepDiagnostics, Timings};
use crate::filters::{FilterChain, TokenSampler};
use crate::moments::ValueHeads;
use crate::{DecodeError, PlanRng};
use ndarray::{Array2, Axis};
use std::collections::HashSet;
use std::time::{Duration, Instant};
use tt_model::{Logits, ModelError, SequenceModel, Token};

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

/// Samples one token per row of `logits` through `chain` into `out`.
fn sample_rows(
    sampler: &mut TokenSampler,
    logits: &Logits,
    chain: &FilterChain,
    rng: &mut PlanRng,
    out: &mut Vec<Token>,
    step: usize,
    phase: &'static str,
) -> Result<(), DecodeError> {
    out.clear();
    let logits = logits.as_standard_layout();
    for (row, l) in logits.outer_iter().enumerate() {
        let l = row_slice(&l)?;
        // The stop token is not a bin: sampling is conditioned on a real bin (TT would sample
        // it with the model's, normally negligible, probability and then fail to reconstruct).
        let stop = l.len() - 1;
        let token = sampler
            .sample(l, chain, Some(stop), rng)
            .ok_or(DecodeError::EmptyDistribution { step, phase, row })?;
        out.push(token as Token);
    }
    Ok(())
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

fn check_config(name: &'static str, c: &crate::SearchConfig) -> Result<(), DecodeError> {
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
    let (k, m, d, v) = (
        layout.observation_dim,
        layout.action_dim,
        layout.transition_dim(),
        layout.vocab_size,
    );
    check_prefix(prefix, k, d, v)?;
    if heads.vocab_size() != v {
        return Err(DecodeError::InvalidInput(format!(
            "value heads have {} bins, the model {v}",
            heads.vocab_size()
        )));
    }
    let name = decoder.name();
    let cfg = decoder.config().clone();
    check_config(name, &cfg)?;
    let h = cfg.horizon;
    let (temp_r, temp_v) = decoder.moment_temperatures(heads);
    let discounts: Vec<f64> = (0..=h).map(|i| cfg.discount.powi(i as i32)).collect();
    let greedy = FilterChain::greedy();
    let mut model = Timed {
        model,
        time: Duration::ZERO,
    };
    let mut scoring = Duration::ZERO;
    let mut solver = 0.0;

    let max_window = cfg.max_context_transitions * d - 1;
    let mut logits = model.call(0, "begin", |mm| mm.begin(prefix, 1, max_window))?;
    // The initial beams are `beam_width` copies of the prefix (TT's `x.repeat(beam_width, 1)`),
    // all held by model row 0 until the first expansion.
    let mut beams = cfg.beam_width;
    let mut first = true;
    let mut means = Array2::<f64>::zeros((beams, h + 1));
    let mut variances = Array2::<f64>::zeros((beams, h + 1));
    decoder.begin(beams)?;

    let mut sampler = TokenSampler::new();
    let mut tokens: Vec<Token> = Vec::new();
    let mut values: Vec<Token> = Vec::new();
    let mut parents: Vec<usize> = Vec::new();
    let mut new_tokens: Vec<Token> = Vec::new();
    let mut returns: Vec<f64> = Vec::new();
    let mut diagnostics = PlanDiagnostics {
        decoder: name.to_string(),
        ..Default::default()
    };

    for t in 0..h {
        decoder.expand(beams, &mut parents);
        if parents.is_empty() || parents.iter().any(|p| *p >= beams) {
            return Err(DecodeError::Contract {
                decoder: name,
                reason: format!("expand returned parents outside 0..{beams} (or none)"),
            });
        }
        let n = parents.len();
        let rows: Vec<usize> = if first { vec![0; n] } else { parents.clone() };
        first = false;
        model.call(t, "reorder", |mm| mm.reorder(&rows))?;
        logits = logits.select(Axis(0), &rows);
        means = means.select(Axis(0), &parents);
        variances = variances.select(Axis(0), &parents);

        for _ in 0..m {
            sample_rows(
                &mut sampler,
                &logits,
                &cfg.action_filters,
                rng,
                &mut tokens,
                t,
                "action",
            )?;
            logits = model.call(t, "action", |mm| mm.step(&tokens))?;
        }
        for (c, row) in logits.as_standard_layout().outer_iter().enumerate() {
            let mo = heads.reward(row_slice(&row)?, temp_r);
            means[[c, t]] = mo.mean;
            variances[[c, t]] = mo.variance;
        }
        sample_rows(
            &mut sampler,
            &logits,
            &greedy,
            rng,
            &mut tokens,
            t,
            "reward",
        )?;
        logits = model.call(t, "reward", |mm| mm.step(&tokens))?;
        for (c, row) in logits.as_standard_layout().outer_iter().enumerate() {
            let mo = heads.value(row_slice(&row)?, temp_v);
            means[[c, t + 1]] = mo.mean;
            variances[[c, t + 1]] = mo.variance;
        }
        // The value tokens are appended after pruning (`step_and_reorder`), so the model only
        // computes the kept beams; the candidates' histories end at their reward token here.
        sample_rows(&mut sampler, &logits, &greedy, rng, &mut values, t, "value")?;

        returns.clear();
        returns.extend(
            means
                .outer_iter()
                .map(|r| r.iter().zip(&discounts).map(|(x, g)| x * g).sum::<f64>()),
        );
        let new_len = if t > 0 { k } else { 0 } + m + 2;
        new_tokens.clear();
        for (c, value) in values.iter().enumerate() {
            let hist = model.model.history(c);
            new_tokens.extend_from_slice(&hist[hist.len() + 1 - new_len..]);
            new_tokens.push(*value);
        }

        let candidates = Candidates {
            step: t,
            config: &cfg,
            layout,
            parents: &parents,
            beams,
            returns: &returns,
            means: means.view(),
            variances: variances.view(),
            discounts: &discounts,
            new_tokens: &new_tokens,
            new_len,
        };
        let mut diag = StepDiagnostics {
            step: t,
            ..Default::default()
        };
        let score_start = Instant::now();
        let scores = decoder.score(&candidates, &mut diag)?;
        if scores.len() != n {
            return Err(DecodeError::Contract {
                decoder: name,
                reason: format!("score returned {} values for {n} candidates", scores.len()),
            });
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
        scoring += score_start
            .elapsed()
            .saturating_sub(Duration::from_secs_f64(diag.solver_time));
        solver += diag.solver_time;
        if kept.is_empty() || kept.iter().any(|c| *c >= n) {
            return Err(DecodeError::Contract {
                decoder: name,
                reason: format!("prune kept indices outside 0..{n} (or none)"),
            });
        }
        let prefix_len = prefix.len();
        let distinct: HashSet<usize> = kept.iter().copied().collect();
        let sequences: HashSet<(&[Token], Token)> = distinct
            .iter()
            .map(|c| (&model.model.history(*c)[prefix_len..], values[*c]))
            .collect();
        diag.distinct_candidates = distinct.len();
        diag.effective_beam_width = sequences.len();
        diag.returns = returns.clone();

        if t + 1 == h {
            let chosen = decoder.select(&FinalBeams {
                candidates,
                kept: &kept,
                scores: &scores,
            });
            let c = *kept.get(chosen).ok_or(DecodeError::Contract {
                decoder: name,
                reason: format!("select chose beam {chosen} of {}", kept.len()),
            })?;
            let hist = model.model.history(c);
            let mut tokens = hist[hist.len() + 1 - h * d..].to_vec();
            tokens.push(values[c]);
            let plan = Plan {
                tokens,
                value: returns[c],
            };
            diag.kept = kept;
            diagnostics.steps.push(diag);
            diagnostics.chosen_beam = chosen;
            let total = start.elapsed().as_secs_f64();
            let (mt, st) = (model.time.as_secs_f64(), scoring.as_secs_f64());
            diagnostics.timings = Timings {
                model: mt,
                scoring: st,
                solver,
                other: (total - mt - st - solver).max(0.0),
                total,
            };
            return Ok((plan, diagnostics));
        }

        logits = model.call(t, "value", |mm| mm.step_and_reorder(&values, &kept))?;
        means = means.select(Axis(0), &kept);
        variances = variances.select(Axis(0), &kept);
        beams = kept.len();
        diag.kept = kept;
        diagnostics.steps.push(diag);
        for _ in 0..k {
            sample_rows(
                &mut sampler,
                &logits,
                &cfg.observation_filters,
                rng,
                &mut tokens,
                t,
                "observation",
            )?;
            logits = model.call(t, "observation", |mm| mm.step(&tokens))?;
        }
    }
    unreachable!("the loop returns at its last step (horizon >= 1 is checked)")
}
