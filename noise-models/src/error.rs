//! The error type shared by every estimator in this crate.

use thiserror::Error;

/// Why a noise estimate (or one of its building blocks) could not be produced.
///
/// Every estimator validates its input and reports problems through this type instead of
/// panicking.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum NoiseError {
    /// The frame has fewer rows or columns than the estimator needs.
    #[error("frame is {rows}x{cols}, but this estimator needs at least {min}x{min} pixels")]
    FrameTooSmall {
        /// Rows of the offending frame.
        rows: usize,
        /// Columns of the offending frame.
        cols: usize,
        /// Smallest accepted size along each axis.
        min: usize,
    },
    /// A pixel is NaN or infinite (the first one found in row-major order is reported).
    #[error("pixel at row {row}, col {col} is not finite ({value})")]
    NonFinite {
        /// Row of the first non-finite pixel.
        row: usize,
        /// Column of the first non-finite pixel.
        col: usize,
        /// The offending value (NaN or ±inf).
        value: f32,
    },
    /// A parameter is out of its valid range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// Name of the parameter.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// The symmetric eigenvalue iteration did not converge within its iteration budget.
    #[error("eigenvalue iteration did not converge after {iterations} QR sweeps")]
    NoConvergence {
        /// Number of implicit QR steps performed before giving up.
        iterations: usize,
    },
    /// A string did not name a known estimator.
    #[error("unknown noise estimator `{name}`; valid names are: paper, chen, mad")]
    UnknownEstimator {
        /// The string that was given.
        name: String,
    },
}
