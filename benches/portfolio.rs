//! Portfolio step costs on beam-tree instances (TT-style: 25-token transitions, siblings
//! sharing most tokens): QP solve time per backend and N, and the similarity matrix built from
//! scratch versus updated incrementally by one transition.
//!
//! `cargo bench --bench portfolio` (add `-- --quick` or a filter such as `solve/native` to
//! shorten it); docs/portfolio.md has the measured table and the exact command.

use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion, SamplingMode};
use portfolio::instances::BeamTree;
use portfolio::{smc_matrix, BackendKind, PortfolioProblem, SimilarityTracker};
use std::hint::black_box;
use std::time::Duration;

const SIZES: [usize; 6] = [8, 32, 64, 128, 256, 512];
/// Transitions already in the candidates when the portfolio is solved (mid-plan).
const DEPTH: usize = 3;
const SEED: u64 = 2025;

fn tree(n: usize) -> BeamTree {
    BeamTree {
        candidates: n,
        transitions: DEPTH,
        ..BeamTree::default()
    }
}

/// The paper's defaults, delta = 1 and alpha = 0.1.
fn problem(n: usize) -> PortfolioProblem {
    tree(n)
        .problem(SEED, 1.0, 0.1)
        .expect("beam-tree instances are valid")
}

fn solve(c: &mut Criterion) {
    for kind in BackendKind::ALL {
        let mut group = c.benchmark_group(format!("solve/{kind}"));
        // Flat sampling: Clarabel at N = 512 takes about a third of a second per solve.
        group
            .sample_size(10)
            .sampling_mode(SamplingMode::Flat)
            .warm_up_time(Duration::from_millis(300))
            .measurement_time(Duration::from_secs(2));
        let backend = kind.build();
        for n in SIZES {
            let p = problem(n);
            let support = backend
                .solve(&p)
                .map(|s| s.weights.iter().filter(|&&w| w > 1e-9).count())
                .unwrap_or(0);
            eprintln!("{kind} N={n}: support size {support}");
            group.bench_with_input(BenchmarkId::from_parameter(n), &p, |b, p| {
                b.iter(|| backend.solve(black_box(p)).expect("solves"))
            });
        }
        group.finish();
    }
}

fn similarity(c: &mut Criterion) {
    let mut group = c.benchmark_group("similarity");
    group
        .sample_size(20)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(2));
    for n in SIZES {
        let steps = tree(n).steps(SEED);
        let seqs = BeamTree::sequences(&steps);
        let refs: Vec<&[u32]> = seqs.iter().map(|s| s.as_slice()).collect();
        group.bench_with_input(BenchmarkId::new("scratch", n), &refs, |b, refs| {
            b.iter(|| smc_matrix(black_box(refs)).expect("equal lengths"))
        });
        // The tracker after DEPTH - 1 steps, then the last step's extension.
        let mut before = SimilarityTracker::new(1);
        for step in &steps[..DEPTH - 1] {
            before
                .extend(&step.parents, &step.token_slices())
                .expect("valid step");
        }
        let last = &steps[DEPTH - 1];
        let tokens = last.token_slices();
        group.bench_with_input(BenchmarkId::new("incremental", n), &before, |b, before| {
            b.iter_batched_ref(
                || before.clone(),
                |t| {
                    t.extend(black_box(&last.parents), black_box(&tokens))
                        .expect("valid step")
                },
                BatchSize::LargeInput,
            )
        });
        // What a decoder pays per step: the update plus S written into a reused buffer.
        let mut out = ndarray::Array2::zeros((n, n));
        group.bench_with_input(
            BenchmarkId::new("incremental+matrix", n),
            &before,
            |b, before| {
                b.iter_batched_ref(
                    || before.clone(),
                    |t| {
                        t.extend(black_box(&last.parents), black_box(&tokens))
                            .expect("valid step");
                        t.matrix_into(&mut out);
                    },
                    BatchSize::LargeInput,
                )
            },
        );
    }
    group.finish();
}

criterion_group!(benches, solve, similarity);
criterion_main!(benches);
