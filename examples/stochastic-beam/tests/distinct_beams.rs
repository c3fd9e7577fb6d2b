//! No kept beam is duplicated. Compared against the search loop's own count of the distinct
//! token sequences among the kept beams (`effective_beam_width`, computed from the model's
//! histories, independently of the decoder), against the token sequences of the final beams
//! read back from the model, and against TT's beam search, which on the same settings does keep
//! duplicates (so the check can fail).

mod common;

use std::collections::HashSet;

use common::{decoder, plan};
use stochastic_beam::DUPLICATE_SCORE;
use tt_model::SequenceModel;

/// Horizon 3, beam 4, 8 children per beam; TT's cdf filter (0.6) leaves two actions, so every
/// beam's 8 children hold at most 2 distinct ones: at least 6 duplicates per beam and step.
const NARROW: &str = "horizon = 3\nbeam_width = 4\nn_expand = 8";

/// All four actions, beam 8, 6 children per beam.
const WIDE: &str = "horizon = 3\nbeam_width = 8\nn_expand = 6\ncdf_act = \"none\"";

/// Checks that every step kept distinct candidates with distinct sequences, and that
/// duplicates were among the candidates; returns the number kept at each step.
fn check_distinct(params: &str, seed: u64) -> Vec<usize> {
    let mut d = decoder("stochastic_beam", params);
    let (model, _, diag) = plan(d.as_mut(), seed);
    let mut widths = Vec::new();
    for s in &diag.steps {
        let indices: HashSet<usize> = s.kept.iter().copied().collect();
        assert_eq!(indices.len(), s.kept.len(), "step {}: {:?}", s.step, s.kept);
        assert_eq!(s.distinct_candidates, s.kept.len(), "step {}", s.step);
        assert_eq!(s.effective_beam_width, s.kept.len(), "step {}", s.step);
        assert!(s.scores.iter().all(|x| x.is_finite()));
        let duplicates = s.scores.iter().filter(|x| **x == DUPLICATE_SCORE).count();
        assert!(
            duplicates > 0,
            "step {}: no duplicate among the candidates",
            s.step
        );
        assert!(s.kept.iter().all(|c| s.scores[*c] > DUPLICATE_SCORE));
        widths.push(s.kept.len());
    }
    let last = diag.steps.last().unwrap();
    let sequences: HashSet<&[tt_model::Token]> =
        last.kept.iter().map(|c| model.history(*c)).collect();
    assert_eq!(sequences.len(), last.kept.len());
    widths
}

#[test]
fn kept_beams_are_distinct_children() {
    for seed in 0..20 {
        // The root has only two distinct children (actions 2 and 3): fewer than the beam width
        // are kept. Then 2 x 2 = 4 children, then 4 x 2 = 8 of which 4 are kept.
        assert_eq!(check_distinct(NARROW, seed), [2, 4, 4], "seed {seed}");
        let widths = check_distinct(WIDE, seed);
        assert!(widths.iter().all(|w| *w <= 8), "seed {seed}: {widths:?}");
    }
}

#[test]
fn beam_search_keeps_duplicates_on_the_same_settings() {
    let mut d = decoder("beam", NARROW);
    let (_, _, diag) = plan(d.as_mut(), 0);
    let s = &diag.steps[0];
    assert_eq!(s.kept.len(), 4);
    assert!(s.effective_beam_width < s.kept.len(), "{s:?}");
}
