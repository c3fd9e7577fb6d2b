//! The framework as a library: the `pbs` command line ([`cli::main`]) over a runtime
//! [`Registry`] of decoders and QP backends, and the real episode runner ([`runner`]).
//!
//! A user's crate registers its own decoders and backends and runs every subcommand with them:
//!
//! ```no_run
//! fn main() -> std::process::ExitCode {
//!     let registry = pbs::Registry::with_builtins();
//!     // registry.register("my_decoder", ...)?; registry.register_backend("my_qp", ...)?;
//!     pbs::cli::main(registry)
//! }
//! ```
//!
//! `docs/writing-a-decoder.md` ([`guide`]) walks through a complete one.

pub mod cli;
pub mod memory;
pub mod runner;

pub use decoders::{
    BackendSpec, ConfigError, Extension, ParamError, Params, Registry, RegistryError, WithSearch,
};

/// The guide `docs/writing-a-decoder.md`; its examples are compiled and run as doc-tests.
#[doc = include_str!("../docs/writing-a-decoder.md")]
pub mod guide {}
