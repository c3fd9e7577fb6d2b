//! Typed errors: what was wrong with a problem, a similarity update or a solve, and why.

use crate::SolveStatus;

/// Why a [`crate::PortfolioProblem`] could not be built from its inputs.
///
/// Every variant names the offending input so that a decoder can report which candidate or
/// which parameter broke the portfolio step instead of receiving a meaningless solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProblemError {
    /// There are no candidates: the simplex is empty.
    #[error("portfolio problem has no candidates (mu is empty)")]
    Empty,
    /// `mu`, `u` and the similarity matrix disagree on the number of candidates.
    #[error("size mismatch: mu has {mu} entries, u has {u}, similarity is {rows}x{cols}")]
    SizeMismatch {
        /// Length of `mu`.
        mu: usize,
        /// Length of `u`.
        u: usize,
        /// Rows of the similarity matrix.
        rows: usize,
        /// Columns of the similarity matrix.
        cols: usize,
    },
    /// An expected return is NaN or infinite.
    #[error("mu[{index}] = {value} is not finite")]
    NonFiniteMu {
        /// Candidate index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A standard deviation is NaN or infinite.
    #[error("u[{index}] = {value} is not finite")]
    NonFiniteStd {
        /// Candidate index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A standard deviation is negative (a std is a magnitude; a sign flip would silently
    /// turn similarity into anti-correlation).
    #[error("u[{index}] = {value} is negative; standard deviations must be >= 0")]
    NegativeStd {
        /// Candidate index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A similarity entry is NaN or infinite.
    #[error("similarity[{row}, {col}] = {value} is not finite")]
    NonFiniteSimilarity {
        /// Row index.
        row: usize,
        /// Column index.
        col: usize,
        /// The offending value.
        value: f64,
    },
    /// A similarity entry lies outside `[-1, 1]`, impossible for a correlation.
    #[error("similarity[{row}, {col}] = {value} is outside [-1, 1]")]
    SimilarityOutOfRange {
        /// Row index.
        row: usize,
        /// Column index.
        col: usize,
        /// The offending value.
        value: f64,
    },
    /// The similarity matrix is not symmetric.
    #[error(
        "similarity is not symmetric: S[{row}, {col}] = {upper} but S[{col}, {row}] = {lower}"
    )]
    NotSymmetric {
        /// Row index of the upper entry.
        row: usize,
        /// Column index of the upper entry.
        col: usize,
        /// `S[row, col]`.
        upper: f64,
        /// `S[col, row]`.
        lower: f64,
    },
    /// A diagonal entry of the similarity matrix is not 1 (every candidate matches itself).
    #[error("similarity diagonal S[{index}, {index}] = {value}, expected 1")]
    NotUnitDiagonal {
        /// Candidate index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// The risk aversion `delta` is negative or not finite.
    #[error("delta = {0} must be finite and >= 0")]
    InvalidDelta(f64),
    /// The L2 weight `alpha` is negative or not finite.
    #[error("alpha = {0} must be finite and >= 0")]
    InvalidAlpha(f64),
}

/// Why a backend returned no portfolio.
///
/// There is deliberately no fallback from one backend to another inside this crate: a caller
/// that wants one must say so, and will see which backend failed and how.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolveError {
    /// The backend could not set the problem up (it rejected the data or settings).
    #[error("{backend}: setup failed: {reason}")]
    Setup {
        /// Backend name.
        backend: &'static str,
        /// The backend's own description of the failure.
        reason: String,
    },
    /// The backend ran but did not reach an optimal solution.
    #[error("{backend}: did not converge (status {status:?} after {iterations} iterations)")]
    NotConverged {
        /// Backend name.
        backend: &'static str,
        /// The backend's final status.
        status: SolveStatus,
        /// Iterations performed.
        iterations: usize,
    },
}

/// Why a similarity computation or update was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SimilarityError {
    /// Sequences compared by the simple matching coefficient must have one common length.
    #[error("sequence {index} has length {len}, expected the common length {expected}")]
    RaggedSequences {
        /// Index of the first sequence whose length differs.
        index: usize,
        /// Its length.
        len: usize,
        /// The length of sequence 0.
        expected: usize,
    },
    /// A parent index does not name an existing row.
    #[error("parent index {parent} (child {child}) is out of range for {rows} rows")]
    ParentOutOfRange {
        /// Child position.
        child: usize,
        /// The offending parent index.
        parent: usize,
        /// Number of rows in the tracker.
        rows: usize,
    },
    /// `parents` and `new_tokens` disagree on the number of children.
    #[error("{parents} parent indices but {tokens} token blocks")]
    ChildCountMismatch {
        /// Length of `parents`.
        parents: usize,
        /// Length of `new_tokens`.
        tokens: usize,
    },
    /// The new token blocks do not all have the same length.
    #[error("token block {index} has length {len}, expected {expected}")]
    RaggedExtension {
        /// Index of the first block whose length differs.
        index: usize,
        /// Its length.
        len: usize,
        /// The length of block 0.
        expected: usize,
    },
}
