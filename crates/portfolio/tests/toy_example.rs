//! The paper's toy example (PBS, Section 4): every backend must reproduce the exact optimum of
//! the convex problem, derived by hand: on the support {0, 1} stationarity gives
//! `w = (59/112, 53/112, 0)`, and candidate 2's reduced cost is positive.

#![allow(clippy::needless_range_loop)] // index loops mirror the formulas

use ndarray::array;
use portfolio::{BackendKind, PortfolioProblem};

fn toy() -> PortfolioProblem {
    let s = array![[1.0, 0.25, 0.25], [0.25, 1.0, 0.5], [0.25, 0.5, 1.0]];
    PortfolioProblem::new(vec![0.7, 0.4, 0.2], vec![0.6, 0.3, 0.2], s, 1.0, 0.1).unwrap()
}

const EXACT: [f64; 3] = [59.0 / 112.0, 53.0 / 112.0, 0.0];

#[test]
fn closed_form_is_a_kkt_point() {
    // Independent check of the closed form itself, by the certificate.
    let p = toy();
    assert!(p.kkt_residual(&EXACT) < 1e-15, "{:?}", p.kkt(&EXACT));
    assert!((p.objective(&EXACT) - (-0.365_401_785_714_285_7)).abs() < 1e-12);
}

#[test]
fn every_backend_matches_the_closed_form() {
    let p = toy();
    for kind in BackendKind::ALL {
        let sol = kind.build().solve(&p).unwrap();
        let tol = if kind == BackendKind::Native {
            1e-14
        } else {
            1e-6
        };
        for (w, e) in sol.weights.iter().zip(EXACT) {
            assert!(
                (w - e).abs() < tol,
                "{kind}: {:?} vs {EXACT:?}",
                sol.weights
            );
        }
        assert!((sol.objective - p.objective(&EXACT)).abs() < 1e-7, "{kind}");
        assert!(sol.kkt_residual < tol, "{kind}: kkt {}", sol.kkt_residual);
    }
}

#[test]
fn the_papers_literal_sign_is_not_what_is_solved() {
    // The printed problem (maximise w'mu - delta w'Sigma w + alpha w'w) is not concave here:
    // Sigma's smallest eigenvalue is below alpha/delta, so w'(alpha I - delta Sigma)w > 0 along
    // some direction. Check via a feasible direction d (sum 0) with positive curvature of
    // the printed objective, i.e. negative curvature of delta Sigma - alpha I.
    let p = toy();
    let sigma = p.covariance();
    let d = [0.0, 1.0, -1.0];
    let mut quad = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            quad += d[i] * sigma[[i, j]] * d[j];
        }
    }
    let alpha_term: f64 = d.iter().map(|x| x * x).sum::<f64>() * p.alpha();
    assert!(p.delta() * quad - alpha_term < 0.0);
}
