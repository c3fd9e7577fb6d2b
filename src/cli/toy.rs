//! `pbs toy`: the portfolio example of the PBS paper, solved by every registered backend.

use anyhow::Context;
use decoders::{BackendSpec, Registry};
use ndarray::array;
use portfolio::PortfolioProblem;

/// Arguments of `pbs toy`.
#[derive(Debug, clap::Args)]
pub struct ToyArgs {
    /// Risk aversion delta.
    #[arg(long, default_value_t = 1.0)]
    delta: f64,
    /// L2 regularisation alpha.
    #[arg(long, default_value_t = 0.1)]
    alpha: f64,
}

/// Solves the example (mu = (0.7, 0.4, 0.2), u = (0.6, 0.3, 0.2)) with every backend of
/// `registry` (default parameters) and prints the weights.
pub fn run(args: ToyArgs, registry: &Registry) -> anyhow::Result<()> {
    let similarity = array![[1.0, 0.25, 0.25], [0.25, 1.0, 0.5], [0.25, 0.5, 1.0]];
    let problem = PortfolioProblem::new(
        vec![0.7, 0.4, 0.2],
        vec![0.6, 0.3, 0.2],
        similarity,
        args.delta,
        args.alpha,
    )
    .context("building the example portfolio problem")?;
    println!(
        "minimize delta w'Sigma w + alpha w'w - mu'w on the simplex (delta = {}, alpha = {})",
        args.delta, args.alpha
    );
    println!(
        "{:<10} {:>10} {:>10} {:>10} {:>12} {:>10} {:>12}",
        "backend", "w1", "w2", "w3", "objective", "iters", "time"
    );
    for name in registry.backend_names() {
        let backend = registry
            .build_backend(&BackendSpec::named(name))
            .with_context(|| format!("backend {name}"))?;
        let sol = backend
            .solve(&problem)
            .with_context(|| format!("backend {name}"))?;
        println!(
            "{:<10} {:>10.7} {:>10.7} {:>10.7} {:>12.7} {:>10} {:>12?}",
            name,
            sol.weights[0],
            sol.weights[1],
            sol.weights[2],
            sol.objective,
            sol.iterations,
            sol.solve_time
        );
    }
    if args.delta == 1.0 && args.alpha == 0.1 {
        println!(
            "closed form: w = (59/112, 53/112, 0) = ({:.7}, {:.7}, 0)",
            59.0 / 112.0,
            53.0 / 112.0
        );
    }
    Ok(())
}
