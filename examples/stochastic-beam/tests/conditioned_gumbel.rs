//! The stable conditioned Gumbel (Kool et al. 2019, appendix B) against the direct formula
//! `-ln(exp(-T) - exp(-Z) + exp(-G~))` on values where both are accurate in `f64`, against its
//! exact values (`G~ = Z` gives `T`), and, on the search, against the property it is built for:
//! the largest `G` among the root's children is the root's `G`, 0.

mod common;

use common::{decoder, plan};
use stochastic_beam::conditioned_gumbel;

fn direct(t: f64, z: f64, g: f64) -> f64 {
    -((-t).exp() - (-z).exp() + (-g).exp()).ln()
}

#[test]
fn stable_formula_matches_the_direct_one() {
    let mut checked = 0;
    for t in [-20.0, -3.0, -1.0, 0.0, 0.5, 2.0, 10.0] {
        for z in [-15.0, -2.0, 0.0, 1.5, 8.0] {
            for gap in [1e-3, 0.1, 0.69, 0.7, 1.0, 3.0, 12.0] {
                let g = z - gap;
                let (s, d) = (conditioned_gumbel(t, z, g), direct(t, z, g));
                assert!(
                    (s - d).abs() <= 1e-11 * (1.0 + d.abs()),
                    "T {t} Z {z} G~ {g}: stable {s}, direct {d}"
                );
                assert!(s <= t, "T {t} Z {z} G~ {g}: {s}");
                checked += 1;
            }
        }
    }
    assert_eq!(checked, 7 * 5 * 7);
}

#[test]
fn the_maximum_is_conditioned_onto_t_exactly() {
    for (t, z) in [(0.0, -3.2), (-7.5, 1.0), (4.0, 4.0), (-1e6, 2.0)] {
        assert_eq!(conditioned_gumbel(t, z, z), t);
    }
}

#[test]
fn stable_formula_stays_finite_where_the_direct_one_overflows() {
    // exp(800) overflows: the direct formula is not finite; the exact value is
    // -ln(e^800 (1 - e^-1 + e^1)) = T - ln(1 + e - 1/e).
    let (t, z, g) = (-800.0, -799.0, -801.0);
    assert!(!direct(t, z, g).is_finite());
    let s = conditioned_gumbel(t, z, g);
    let expected = t - (1.0 + 1f64.exp() - (-1f64).exp()).ln();
    assert!((s - expected).abs() < 1e-12, "{s} vs {expected}");
}

#[test]
fn the_best_child_of_the_root_has_the_roots_g() {
    let mut d = decoder(
        "stochastic_beam",
        "horizon = 2\nbeam_width = 3\nn_expand = 5\ncdf_act = \"none\"",
    );
    for seed in 0..10 {
        let (_, _, diag) = plan(d.as_mut(), seed);
        let s = &diag.steps[0];
        let best = s.scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(best, 0.0, "seed {seed}");
        assert_eq!(s.scores[s.kept[0]], 0.0);
    }
}
