//! `pbs-sbs`: the framework's command line (`run`, `dry-run`, `slurm`, `report`, `merge`, `toy`)
//! with the built-in decoders and `stochastic_beam`.

fn main() -> std::process::ExitCode {
    let registry = stochastic_beam::registry().expect("`stochastic_beam` is not a built-in name");
    pbs::cli::main(registry)
}
