//! Portfolio step costs on beam-tree instances (TT-style: 25-token transitions, siblings
//! sharing most tokens): QP solve time per backend and N, and the similarity matrix built from
//! scratch versus updated incrementally by one transition. Then the problems PBS itself poses on
//! the shipped hopper-medium-v5-xl model at TT's hopper search (horizon 15, beam 128, so N = 256),
//! recorded while it plans from the prefixes of a real closed-loop episode, each backend timed on
//! all of them (`pbs/<backend>`; `PBS_BENCH_SHIPPED=0` skips it).
//!
//! `cargo bench --bench portfolio` (add `-- --quick` or a filter such as `solve/native` or
//! `pbs/native` to shorten it); docs/portfolio.md has the measured table and the exact command.

#[allow(dead_code)] // the TT-sized model is for the other benches
mod common;

use criterion::{criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion, SamplingMode};
use decoders::config::TtSearchParams;
use decoders::pbs::{Pbs, PbsParams};
use decoders::{Decoder, PlanRng};
use portfolio::instances::BeamTree;
use portfolio::{
    smc_matrix, BackendKind, Portfolio, PortfolioProblem, QpBackend, SimilarityTracker, SolveError,
};
use rand::SeedableRng;
use std::hint::black_box;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tt_model::{OnnxModel, OnnxOptions, SequenceModel};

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

/// The native backend, keeping a copy of every problem it is asked to solve.
struct Recording {
    inner: Box<dyn QpBackend>,
    problems: Arc<Mutex<Vec<PortfolioProblem>>>,
}

impl QpBackend for Recording {
    fn name(&self) -> &'static str {
        self.inner.name()
    }

    fn solve(&self, problem: &PortfolioProblem) -> Result<Portfolio, SolveError> {
        self.problems
            .lock()
            .expect("one planner at a time")
            .push(problem.clone());
        self.inner.solve(problem)
    }
}

/// Every problem PBS poses in three steady-state planning steps of hopper-medium-v5-xl at TT's
/// hopper search (15 horizon steps each, N = 256 candidates).
fn pbs_problems() -> Vec<PortfolioProblem> {
    use common::shipped::{heads, model_dir, search_table, steady_prefixes};
    let (horizon, beam_width) = (15, 128);
    let mut model = OnnxModel::load(model_dir("hopper-medium-v5-xl"), OnnxOptions::default())
        .expect("load a shipped model");
    let prefixes = steady_prefixes(
        &mut model,
        "Hopper-v5",
        &search_table(horizon, beam_width),
        8,
    );
    let search = TtSearchParams {
        horizon,
        beam_width,
        n_expand: 2,
        ..TtSearchParams::default()
    };
    let problems = Arc::new(Mutex::new(Vec::new()));
    let recording = Recording {
        inner: BackendKind::Native.build(),
        problems: Arc::clone(&problems),
    };
    let mut pbs = Pbs::with_backends(&search, &PbsParams::default(), vec![Box::new(recording)])
        .expect("PBS at TT's hopper search");
    let heads = heads(&model);
    for (i, prefix) in prefixes.iter().enumerate() {
        let mut rng = PlanRng::seed_from_u64(i as u64);
        pbs.plan(
            &mut model as &mut dyn SequenceModel,
            &heads,
            prefix,
            &mut rng,
        )
        .expect("plan");
    }
    let problems = problems.lock().expect("planning is over").clone();
    problems
}

fn pbs_instances(c: &mut Criterion) {
    if std::env::var("PBS_BENCH_SHIPPED").as_deref() == Ok("0") {
        return;
    }
    let problems = pbs_problems();
    let mut group = c.benchmark_group("pbs");
    group
        .sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(3));
    for kind in BackendKind::ALL {
        let backend = kind.build();
        let (mut iterations, mut support) = (0, 0);
        for p in &problems {
            let s = backend.solve(p).expect("solves");
            iterations += s.iterations;
            support += s.weights.iter().filter(|&&w| w > 1e-9).count();
        }
        eprintln!(
            "{kind}: {} problems of N = {}, {:.1} iterations and {:.1} candidates held per solve",
            problems.len(),
            problems.first().map_or(0, PortfolioProblem::len),
            iterations as f64 / problems.len() as f64,
            support as f64 / problems.len() as f64
        );
        group.bench_with_input(BenchmarkId::from_parameter(kind), &problems, |b, ps| {
            b.iter(|| {
                for p in ps {
                    black_box(backend.solve(black_box(p)).expect("solves"));
                }
            })
        });
    }
    group.finish();
}

criterion_group!(benches, solve, similarity, pbs_instances);
criterion_main!(benches);
