//! Decoders that plan with a Trajectory Transformer, all instances of one loop (Portfolio Beam
//! Search paper, Alg. 1): expand the beams, score the candidates, prune to the next beams.
//!
//! - [`Decoder`]: the trait (score / prune, optionally expand / select), run by a shared search
//!   loop that reproduces TT's `beam_plan` mechanics.
//! - Decoders: [`BeamSearch`] (`beam`, TT's baseline), [`DiverseBeam`] (`diverse_beam`),
//!   [`Sampling`] (`sampling`), [`Pbs`] (`pbs`, Portfolio Beam Search).
//! - [`filters`]: temperature, top-k, TT's cdf filter, nucleus, composable in a chain.
//! - [`Registry`]: every decoder kind and QP backend configs can name, each with typed
//!   [`Params`] resolved once from TOML; built-ins from [`Registry::with_builtins`], a user's own
//!   added with [`Registry::register`] and [`Registry::register_backend`].
//! - [`Planner`]: TT's closed loop (`plan.py`): context, prefix, plan, execute the first action.
//!
//! Reproducibility: every random choice draws from the [`PlanRng`] passed in, so a fixed seed
//! gives a fixed plan.

pub mod backends;
pub mod beam;
pub mod config;
pub mod decoder;
pub mod diagnostics;
pub mod diverse_beam;
mod error;
mod exp;
pub mod filter_params;
pub mod filters;
pub mod moments;
pub mod params;
pub mod pbs;
mod planner;
pub mod registry;
pub mod sampling;
mod search;

pub use backends::BackendSpec;
pub use beam::BeamSearch;
pub use decoder::{Candidates, Decoder, FinalBeams, Plan, SearchConfig};
pub use diagnostics::{
    PlanDiagnostics, Recovery, SolveFailure, SolveReport, SolverEvent, StepDiagnostics, Timings,
};
pub use diverse_beam::DiverseBeam;
pub use error::{ConfigError, DecodeError};
pub use moments::ValueHeads;
pub use params::{Extension, ParamError, Params, WithSearch};
pub use pbs::Pbs;
pub use planner::{Planner, PlannerConfig, VALUE_PLACEHOLDER};
pub use registry::{build_decoder, Registry, RegistryError};
pub use sampling::Sampling;
/// The model interface a decoder plans with, so a decoder's crate needs no other dependency.
pub use tt_model::{Layout, SequenceModel, Token};

/// The random number generator of planning: a named, portable algorithm so that a seed gives
/// the same plan on every machine.
pub type PlanRng = rand_chacha::ChaCha8Rng;
