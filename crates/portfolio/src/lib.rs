//! The mathematical core of Portfolio Beam Search: the mean-variance problem over decoding
//! candidates, the similarity matrices that give it its covariance, and interchangeable QP
//! backends that solve it.
//!
//! A decoding step builds `S` with a [`SimilarityTracker`] (incrementally, as children extend
//! their parents), wraps it with the candidates' expected returns and stds in a
//! [`PortfolioProblem`], and asks a [`QpBackend`] (chosen by [`BackendKind`], as configs name
//! it) for a [`Portfolio`] of weights on the simplex.

#![deny(missing_docs)]

/// `fn $name(args)` that runs the function `$portable` (an `#[inline(always)]` loop) compiled
/// with the target feature `$feature` where the CPU has it, and as built otherwise. Only for
/// loops whose every value gets the same operations in the same order at any vector width
/// (Rust never fuses a multiply and an add on its own), so both paths give the same bits.
macro_rules! wider_where_available {
    ($(#[$doc:meta])* fn $name:ident($($arg:ident: $ty:ty),* $(,)?) = $portable:ident, $feature:tt) => {
        $(#[$doc])*
        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = $feature)]
                fn wide($($arg: $ty),*) {
                    $portable($($arg),*)
                }
                if std::arch::is_x86_feature_detected!($feature) {
                    // SAFETY: the CPU supports the feature, checked just above.
                    unsafe { wide($($arg),*) };
                    return;
                }
            }
            $portable($($arg),*)
        }
    };
}

mod backend;
mod clarabel_backend;
mod error;
mod events;
pub mod instances;
mod native;
mod osqp_backend;
mod problem;
mod similarity;
mod solution;

pub use backend::{BackendKind, QpBackend, UnknownBackend};
pub use clarabel_backend::ClarabelBackend;
pub use error::{ProblemError, SimilarityError, SolveError};
pub use events::{Recovery, SolveFailure, SolveReport, SolverEvent};
pub use native::NativeBackend;
pub use osqp_backend::OsqpBackend;
pub use problem::{Kkt, PortfolioProblem};
pub use similarity::{smc_matrix, SimilarityTracker};
pub use solution::{Portfolio, SolveStatus};
