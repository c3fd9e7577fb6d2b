//! `pbs`: the command line of the framework with the built-in decoders and QP backends.

fn main() -> std::process::ExitCode {
    pbs::cli::main(pbs::Registry::with_builtins())
}
