//! Bad problem data is rejected with an error that names the input and the reason; a
//! backend that stops early reports its status instead of returning weights.

use ndarray::{array, Array2};
use portfolio::{
    BackendKind, ClarabelBackend, NativeBackend, OsqpBackend, PortfolioProblem, ProblemError,
    QpBackend, SolveError, SolveStatus,
};

fn s2() -> Array2<f64> {
    array![[1.0, 0.5], [0.5, 1.0]]
}

fn make(
    mu: Vec<f64>,
    u: Vec<f64>,
    s: Array2<f64>,
    delta: f64,
    alpha: f64,
) -> Result<PortfolioProblem, ProblemError> {
    PortfolioProblem::new(mu, u, s, delta, alpha)
}

#[test]
fn invalid_inputs_name_the_problem() {
    use ProblemError::*;
    assert_eq!(
        make(vec![], vec![], Array2::zeros((0, 0)), 1.0, 0.1),
        Err(Empty)
    );
    assert_eq!(
        make(vec![0.0; 2], vec![1.0], s2(), 1.0, 0.1),
        Err(SizeMismatch {
            mu: 2,
            u: 1,
            rows: 2,
            cols: 2
        })
    );
    assert_eq!(
        make(vec![0.0; 3], vec![1.0; 3], s2(), 1.0, 0.1),
        Err(SizeMismatch {
            mu: 3,
            u: 3,
            rows: 2,
            cols: 2
        })
    );
    assert!(matches!(
        make(vec![0.0, f64::NAN], vec![1.0; 2], s2(), 1.0, 0.1),
        Err(NonFiniteMu { index: 1, .. })
    ));
    assert_eq!(
        make(vec![f64::INFINITY, 0.0], vec![1.0; 2], s2(), 1.0, 0.1),
        Err(NonFiniteMu {
            index: 0,
            value: f64::INFINITY
        })
    );
    assert!(matches!(
        make(vec![0.0; 2], vec![f64::NAN, 1.0], s2(), 1.0, 0.1),
        Err(NonFiniteStd { index: 0, .. })
    ));
    assert_eq!(
        make(vec![0.0; 2], vec![1.0, -0.5], s2(), 1.0, 0.1),
        Err(NegativeStd {
            index: 1,
            value: -0.5
        })
    );
    assert_eq!(
        make(
            vec![0.0; 2],
            vec![1.0; 2],
            array![[1.0, 0.5], [0.4, 1.0]],
            1.0,
            0.1
        ),
        Err(NotSymmetric {
            row: 0,
            col: 1,
            upper: 0.5,
            lower: 0.4
        })
    );
    assert_eq!(
        make(
            vec![0.0; 2],
            vec![1.0; 2],
            array![[1.0, 0.5], [0.5, 0.9]],
            1.0,
            0.1
        ),
        Err(NotUnitDiagonal {
            index: 1,
            value: 0.9
        })
    );
    assert_eq!(
        make(
            vec![0.0; 2],
            vec![1.0; 2],
            array![[1.0, 1.5], [1.5, 1.0]],
            1.0,
            0.1
        ),
        Err(SimilarityOutOfRange {
            row: 0,
            col: 1,
            value: 1.5
        })
    );
    assert!(matches!(
        make(
            vec![0.0; 2],
            vec![1.0; 2],
            array![[1.0, f64::NAN], [f64::NAN, 1.0]],
            1.0,
            0.1
        ),
        Err(NonFiniteSimilarity { row: 0, col: 1, .. })
    ));
    assert_eq!(
        make(vec![0.0; 2], vec![1.0; 2], s2(), -1.0, 0.1),
        Err(InvalidDelta(-1.0))
    );
    assert_eq!(
        make(vec![0.0; 2], vec![1.0; 2], s2(), 1.0, -0.1),
        Err(InvalidAlpha(-0.1))
    );
    assert!(matches!(
        make(vec![0.0; 2], vec![1.0; 2], s2(), f64::NAN, 0.1),
        Err(InvalidDelta(_))
    ));
    // The messages say what and why.
    let msg = make(vec![0.0; 2], vec![1.0, -0.5], s2(), 1.0, 0.1)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("u[1]") && msg.contains("negative"), "{msg}");
}

#[test]
fn backend_names_round_trip_through_toml_and_from_str() {
    #[derive(serde::Deserialize, serde::Serialize)]
    struct Cfg {
        backend: BackendKind,
    }
    for kind in BackendKind::ALL {
        let text = toml::to_string(&Cfg { backend: kind }).unwrap();
        assert_eq!(text.trim(), format!("backend = \"{kind}\""));
        assert_eq!(toml::from_str::<Cfg>(&text).unwrap().backend, kind);
        assert_eq!(kind.to_string().parse::<BackendKind>().unwrap(), kind);
        assert_eq!(kind.build().name(), kind.name());
    }
    assert!("gurobi"
        .parse::<BackendKind>()
        .unwrap_err()
        .to_string()
        .contains("gurobi"));
    assert!(toml::from_str::<Cfg>("backend = \"Native\"").is_err());
}

#[test]
fn non_convergence_is_reported_not_hidden() {
    let p = portfolio::instances::BeamTree {
        candidates: 30,
        ..Default::default()
    }
    .problem(7, 1.0, 0.1)
    .unwrap();
    let capped: [(Box<dyn QpBackend>, SolveStatus); 3] = [
        (
            Box::new(NativeBackend::default().with_max_iterations(1)),
            SolveStatus::MaxIterations,
        ),
        (
            Box::new(ClarabelBackend { max_iterations: 1 }),
            SolveStatus::MaxIterations,
        ),
        (
            Box::new(OsqpBackend {
                max_iterations: 1,
                ..OsqpBackend::default()
            }),
            SolveStatus::MaxIterations,
        ),
    ];
    for (backend, expected) in capped {
        match backend.solve(&p) {
            Err(SolveError::NotConverged {
                backend: name,
                status,
                ..
            }) => {
                assert_eq!(name, backend.name());
                assert_eq!(status, expected, "{name}");
            }
            other => panic!("{}: expected NotConverged, got {other:?}", backend.name()),
        }
    }
}

#[test]
fn similarity_round_trips_through_the_problem() {
    // Row-major input is taken without a copy; transposed (column-major) input is copied in
    // logical order. Both give back the same matrix.
    let s = array![[1.0, 0.5, 0.2], [0.5, 1.0, 0.1], [0.2, 0.1, 1.0]];
    let p = make(vec![0.0; 3], vec![1.0; 3], s.clone(), 1.0, 0.1).unwrap();
    assert_eq!(p.similarity(), s);
    let f = make(
        vec![0.0; 3],
        vec![1.0; 3],
        s.clone().reversed_axes(),
        1.0,
        0.1,
    )
    .unwrap();
    assert_eq!(f.into_similarity(), s);
}

#[test]
fn degenerate_problems_solve_on_every_backend() {
    // One candidate: the whole budget; no risk and no L2 (a linear program): the best return;
    // zero stds with alpha > 0: the simplex projection of mu / (2 alpha), here (0.75, 0.25).
    let one = make(vec![0.3], vec![0.2], array![[1.0]], 1.0, 0.1).unwrap();
    let lp = make(vec![0.1, 0.4, 0.2], vec![0.5; 3], Array2::eye(3), 0.0, 0.0).unwrap();
    let riskless = make(vec![0.2, 0.0], vec![0.0, 0.0], s2(), 1.0, 0.2).unwrap();
    for kind in BackendKind::ALL {
        let tol = if kind == BackendKind::Native {
            1e-15
        } else {
            1e-5
        };
        let w = kind.build().solve(&one).unwrap().weights;
        assert!((w[0] - 1.0).abs() < tol, "{kind}: {w:?}");
        let w = kind.build().solve(&lp).unwrap().weights;
        assert!((w[1] - 1.0).abs() < tol, "{kind}: {w:?}");
        let w = kind.build().solve(&riskless).unwrap().weights;
        assert!(
            (w[0] - 0.75).abs() < tol && (w[1] - 0.25).abs() < tol,
            "{kind}: {w:?}"
        );
    }
}

#[test]
fn one_backend_solves_from_many_threads() {
    // The native backend reuses one workspace; concurrent callers must still get exact answers.
    let backend = std::sync::Arc::new(NativeBackend::default());
    let p = std::sync::Arc::new(
        portfolio::instances::BeamTree {
            candidates: 64,
            ..Default::default()
        }
        .problem(3, 1.0, 0.1)
        .unwrap(),
    );
    let reference = backend.solve(&p).unwrap().weights;
    let handles: Vec<_> = (0..4)
        .map(|_| {
            let (b, p) = (backend.clone(), p.clone());
            std::thread::spawn(move || {
                (0..50)
                    .map(|_| b.solve(&p).unwrap().weights)
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    for h in handles {
        for w in h.join().unwrap() {
            assert_eq!(w, reference);
        }
    }
}

/// The checks as a plain row-major scan over `S` (what `PortfolioProblem::new` must report
/// whatever its own traversal): entries first, then row by row the diagonal and the mirror.
fn reference_similarity_error(s: &Array2<f64>) -> Option<ProblemError> {
    use ProblemError::*;
    const TOL: f64 = 1e-12;
    for ((row, col), &value) in s.indexed_iter() {
        if !value.is_finite() {
            return Some(NonFiniteSimilarity { row, col, value });
        }
        if value.abs() > 1.0 + TOL {
            return Some(SimilarityOutOfRange { row, col, value });
        }
    }
    let n = s.nrows();
    for i in 0..n {
        if (s[[i, i]] - 1.0).abs() > TOL {
            return Some(NotUnitDiagonal {
                index: i,
                value: s[[i, i]],
            });
        }
        for j in (i + 1)..n {
            if (s[[i, j]] - s[[j, i]]).abs() > TOL {
                return Some(NotSymmetric {
                    row: i,
                    col: j,
                    upper: s[[i, j]],
                    lower: s[[j, i]],
                });
            }
        }
    }
    None
}

#[test]
fn similarity_defects_are_reported_as_a_row_major_scan_finds_them() {
    // Against the plain scan above, on valid matrices (sizes around the checker's 32-wide
    // tiles) with zero to three planted defects of every kind.
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for case in 0..600 {
        let n = [1, 2, 5, 31, 32, 33, 64, 70][case % 8];
        let mut s = Array2::from_shape_fn((n, n), |(i, j)| {
            if i == j {
                1.0
            } else {
                1.0 / (1.0 + (i as f64 - j as f64).abs())
            }
        });
        for _ in 0..rng.random_range(0..4) {
            let (i, j) = (rng.random_range(0..n), rng.random_range(0..n));
            s[[i, j]] = match rng.random_range(0..5) {
                0 => f64::NAN,
                1 => 1.5,
                2 => -1.0 - 1e-9,
                3 => s[[i, j]] + 1e-6,
                _ => s[[i, j]] + 1e-13,
            };
        }
        let want = reference_similarity_error(&s);
        let got = make(vec![0.0; n], vec![1.0; n], s, 1.0, 0.1).err();
        // NaN != NaN: compare the reports as text.
        assert_eq!(
            format!("{got:?}"),
            format!("{want:?}"),
            "case {case}, n = {n}"
        );
    }
}
