//! The [`Decoder`] trait: paper Alg. 1 (expand / score / prune) as three hooks, run by one
//! shared search loop (what the provided [`Decoder::plan`] runs).
//!
//! The loop owns everything that is the same for every decoder: driving the model, sampling
//! action tokens through the decoder's filter chain, greedy reward/value tokens with their raw
//! softmax kept for the moments, the discounted return of every candidate, observation tokens
//! after pruning, timings. A decoder only says which beams to expand, how to score the
//! candidates and which to keep.

use std::collections::BTreeMap;

use crate::diagnostics::{PlanDiagnostics, StepDiagnostics};
use crate::filters::FilterChain;
use crate::moments::ValueHeads;
use crate::{DecodeError, PlanRng};
use ndarray::ArrayView2;
use tt_model::{Layout, SequenceModel, Token};

/// The parameters of TT's search loop that every decoder shares.
#[derive(Debug, Clone)]
pub struct SearchConfig {
    /// Planning horizon `H` (transitions).
    pub horizon: usize,
    /// Beams kept after each prune `b`.
    pub beam_width: usize,
    /// Children per beam at each expansion (TT's `n_expand`).
    pub n_expand: usize,
    /// Context limit: every forward pass sees at most `max_context_transitions * D - 1` tokens.
    pub max_context_transitions: usize,
    /// Discount `gamma` of the return estimate.
    pub discount: f64,
    /// Filters applied before sampling each action token.
    pub action_filters: FilterChain,
    /// Filters applied before sampling each observation token.
    pub observation_filters: FilterChain,
}

/// The candidates of one planning step, as the scoring and pruning hooks see them.
#[derive(Debug, Clone, Copy)]
pub struct Candidates<'a> {
    /// Planning step `t` (0-based).
    pub step: usize,
    /// The search parameters.
    pub config: &'a SearchConfig,
    /// The token layout.
    pub layout: Layout,
    /// Beam slot (in the previous step's kept beams) each candidate extends. At step 0 every
    /// beam is a copy of the prefix (TT's `x.repeat(beam_width, 1)`), so candidates of
    /// different parents can be the same sequence there.
    pub parents: &'a [usize],
    /// Number of beams the candidates were expanded from.
    pub beams: usize,
    /// Discounted return estimate of each candidate: `sum_{i<=t} g^i E[r_i] + g^{t+1} E[R_t]`
    /// under the decoder's [`Decoder::moment_temperatures`].
    pub returns: &'a [f64],
    /// Per candidate, `[E[r_0], ..., E[r_t], E[R_t], 0...]`: shape `[n, H + 1]`.
    pub means: ArrayView2<'a, f64>,
    /// Per candidate, `[Var r_0, ..., Var r_t, Var R_t, 0...]`: shape `[n, H + 1]`.
    pub variances: ArrayView2<'a, f64>,
    /// `g^0 .. g^H`.
    pub discounts: &'a [f64],
    /// Tokens generated since the parent's last scoring, `new_len` per candidate: the
    /// observation tokens sampled after the previous prune (none at `t = 0`), then the action,
    /// reward and value tokens of this step.
    pub new_tokens: &'a [Token],
    /// The log-probability of each token of `new_tokens` under the model's raw softmax (the
    /// logits as the model gave them, stop column included, before any filter or temperature),
    /// in the same layout.
    pub new_log_probs: &'a [f64],
    /// Per candidate, the raw-softmax log-probability of its whole generated sequence: the sum
    /// over every token generated since the plan began (observations, actions, rewards,
    /// values), `new_log_probs` of this step included.
    pub sequence_log_probs: &'a [f64],
    /// Tokens per candidate in `new_tokens`.
    pub new_len: usize,
}

impl<'a> Candidates<'a> {
    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.parents.len()
    }

    /// Whether there are no candidates.
    pub fn is_empty(&self) -> bool {
        self.parents.is_empty()
    }

    /// Tokens candidate `c` added since its parent was scored.
    pub fn new_tokens_of(&self, c: usize) -> &'a [Token] {
        &self.new_tokens[c * self.new_len..(c + 1) * self.new_len]
    }

    /// The raw-softmax log-probabilities of [`Candidates::new_tokens_of`]`(c)`.
    pub fn new_log_probs_of(&self, c: usize) -> &'a [f64] {
        &self.new_log_probs[c * self.new_len..(c + 1) * self.new_len]
    }

    /// The action tokens candidate `c` sampled at this step.
    pub fn actions_of(&self, c: usize) -> &'a [Token] {
        let t = self.new_tokens_of(c);
        let m = self.layout.action_dim;
        &t[t.len() - m - 2..t.len() - 2]
    }
}

/// The beams left after the last prune, from which the executed plan is chosen.
#[derive(Debug, Clone, Copy)]
pub struct FinalBeams<'a> {
    /// The last step's candidates.
    pub candidates: Candidates<'a>,
    /// The kept candidate of each final beam.
    pub kept: &'a [usize],
    /// The last step's scores.
    pub scores: &'a [f64],
}

/// The chosen plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The last `H` transitions of the chosen beam (`H * D` tokens), starting with the current
    /// observation.
    pub tokens: Vec<Token>,
    /// Its discounted return estimate.
    pub value: f64,
    /// The raw-softmax log-probability of every token the search generated for it.
    pub log_prob: f64,
}

impl Plan {
    /// The action tokens of planned transition `i`.
    pub fn action_tokens(&self, layout: Layout, i: usize) -> &[Token] {
        let d = layout.transition_dim();
        let start = i * d + layout.observation_dim;
        &self.tokens[start..start + layout.action_dim]
    }
}

/// A planning algorithm in the shape of paper Alg. 1.
///
/// Implement [`score`](Decoder::score) and [`prune`](Decoder::prune); override
/// [`expand`](Decoder::expand) to change which beams get children, and
/// [`select`](Decoder::select) to change which final beam supplies the plan. See
/// `docs/writing-a-decoder.md`.
pub trait Decoder: Send + std::fmt::Debug {
    /// Registry name (e.g. `"beam"`).
    fn name(&self) -> &'static str;

    /// The shared search parameters.
    fn config(&self) -> &SearchConfig;

    /// Temperatures `(reward, value)` dividing the reward/value logits for the moments. TT's
    /// beam search uses the raw softmax, hence the default `(1, 1)`.
    fn moment_temperatures(&self, _heads: &ValueHeads) -> (f64, f64) {
        (1.0, 1.0)
    }

    /// Called once at the start of every plan, with the number of (identical) initial beams,
    /// so a decoder can reset per-plan state.
    fn begin(&mut self, _beams: usize) -> Result<(), DecodeError> {
        Ok(())
    }

    /// Expand: the parent beam of each candidate. TT's default repeats the whole batch
    /// `n_expand` times (`x.repeat(n_expand, 1)`: candidate `j * beams + i` extends beam `i`).
    fn expand(&mut self, beams: usize, parents: &mut Vec<usize>) {
        parents.clear();
        for _ in 0..self.config().n_expand {
            parents.extend(0..beams);
        }
    }

    /// Score: one weight per candidate (higher is better for rank-based pruning, a
    /// probability for sampling-based pruning). `rng` is the plan's generator, for scores that
    /// are themselves random (stochastic beam search's Gumbel perturbations); the built-in
    /// decoders draw nothing here.
    fn score(
        &mut self,
        candidates: &Candidates<'_>,
        rng: &mut PlanRng,
        diag: &mut StepDiagnostics,
    ) -> Result<Vec<f64>, DecodeError>;

    /// Prune: the candidates kept as the next beams, in beam order (duplicates allowed).
    fn prune(
        &mut self,
        candidates: &Candidates<'_>,
        scores: &[f64],
        rng: &mut PlanRng,
        diag: &mut StepDiagnostics,
    ) -> Result<Vec<usize>, DecodeError>;

    /// Select: the final beam (index into `kept`) whose plan is executed. Default: the
    /// highest return estimate, first on ties (TT's `values.argmax()`).
    fn select(&self, beams: &FinalBeams<'_>) -> usize {
        argmax_by(beams.kept, |c| beams.candidates.returns[c])
    }

    /// The decoder's metrics of one finished plan, one value per name: what an episode's
    /// record keeps per executed step (series `<name>`) and summarises (`mean_<name>`).
    /// Default: the mean over the plan's steps of each metric the steps reported with
    /// [`StepDiagnostics::metric`] (non-finite values skipped; a metric no step reported is
    /// left out). Override it for metrics of the plan as a whole.
    fn plan_metrics(&self, plan: &PlanDiagnostics, out: &mut BTreeMap<String, f64>) {
        step_means(plan, out);
    }

    /// Plans from `prefix` (context transitions followed by the current observation).
    fn plan(
        &mut self,
        model: &mut dyn SequenceModel,
        heads: &ValueHeads,
        prefix: &[Token],
        rng: &mut PlanRng,
    ) -> Result<(Plan, PlanDiagnostics), DecodeError> {
        crate::search::run(self, model, heads, prefix, rng)
    }
}

/// The mean over `plan`'s steps of each step metric, over the steps where it is finite (the
/// default [`Decoder::plan_metrics`]).
pub fn step_means(plan: &PlanDiagnostics, out: &mut BTreeMap<String, f64>) {
    let mut sums: BTreeMap<&str, (f64, usize)> = BTreeMap::new();
    for (name, x) in plan.steps.iter().flat_map(|s| &s.metrics) {
        if x.is_finite() {
            let e = sums.entry(name).or_default();
            e.0 += x;
            e.1 += 1;
        }
    }
    for (name, (sum, n)) in sums {
        out.insert(name.to_string(), sum / n as f64);
    }
}

/// Index of the largest `key(items[i])`, first on ties; 0 for an empty slice.
pub fn argmax_by(items: &[usize], key: impl Fn(usize) -> f64) -> usize {
    let mut best = 0;
    let mut best_v = f64::NEG_INFINITY;
    for (i, c) in items.iter().enumerate() {
        let v = key(*c);
        if v > best_v {
            best = i;
            best_v = v;
        }
    }
    best
}

/// Indices of the `k` largest scores in descending order, lower index first on ties (a stable
/// version of TT's `torch.topk`).
pub fn top_k_indices(scores: &[f64], k: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len()).collect();
    let cmp = |a: &usize, b: &usize| scores[*b].total_cmp(&scores[*a]).then(a.cmp(b));
    if k < idx.len() {
        idx.select_nth_unstable_by(k, cmp);
        idx.truncate(k);
    }
    idx.sort_unstable_by(cmp);
    idx
}
