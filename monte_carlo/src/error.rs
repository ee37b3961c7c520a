//! The error type for bad input.
//!
//! Every public function that can be handed a value outside its domain validates it and returns
//! [`TheoryError`]. Mathematical outcomes (a vacuous bound, a theorem whose hypotheses fail) are
//! never errors: they are values of the result types.

use thiserror::Error;

/// Bad input to a function of this crate. Each message names the offending argument, its value
/// and what it must be instead.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TheoryError {
    /// A floating-point argument is NaN or infinite.
    #[error("{name} must be a finite number, got {value}; pass a finite value")]
    NotFinite {
        /// The argument's name as the caller knows it.
        name: &'static str,
        /// The value received.
        value: f64,
    },
    /// A floating-point argument lies outside its domain.
    #[error("{name} = {value} is out of range; it must satisfy {expected}")]
    OutOfRange {
        /// The argument's name as the caller knows it.
        name: &'static str,
        /// The value received.
        value: f64,
        /// The condition it has to satisfy, e.g. `0 < p <= 1`.
        expected: &'static str,
    },
    /// An integer argument (a count, a dimension) lies outside its domain.
    #[error("{name} = {value} is out of range; it must satisfy {expected}")]
    CountOutOfRange {
        /// The argument's name as the caller knows it.
        name: &'static str,
        /// The value received.
        value: u64,
        /// The condition it has to satisfy, e.g. `samples >= 1`.
        expected: &'static str,
    },
    /// Two vectors that must have the same length do not.
    #[error(
        "{name} has length {got} but the ambient space has dimension {expected}; pass a vector of length {expected}"
    )]
    DimensionMismatch {
        /// The argument's name as the caller knows it.
        name: &'static str,
        /// Its length.
        got: usize,
        /// The length it must have.
        expected: usize,
    },
    /// A point at which a quantity is undefined (e.g. on the manifold, where the normal is not defined).
    #[error("{what} is undefined at this point: {why}")]
    Undefined {
        /// The quantity that cannot be evaluated.
        what: &'static str,
        /// Why, and what to do instead.
        why: &'static str,
    },
}

/// Shorthand for results of this crate.
pub type Result<T> = std::result::Result<T, TheoryError>;

/// Returns `value` if it is finite.
pub(crate) fn finite(name: &'static str, value: f64) -> Result<f64> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(TheoryError::NotFinite { name, value })
    }
}

/// Returns `value` if it is finite and strictly positive.
pub(crate) fn positive(name: &'static str, value: f64) -> Result<f64> {
    finite(name, value)?;
    if value > 0.0 {
        Ok(value)
    } else {
        Err(TheoryError::OutOfRange {
            name,
            value,
            expected: "value > 0",
        })
    }
}

/// Returns `p` if `0 < p <= 1`.
pub(crate) fn probability(name: &'static str, p: f64) -> Result<f64> {
    finite(name, p)?;
    if p > 0.0 && p <= 1.0 {
        Ok(p)
    } else {
        Err(TheoryError::OutOfRange {
            name,
            value: p,
            expected: "0 < p <= 1",
        })
    }
}

/// Returns `alpha` if `0 < alpha < 1`.
pub(crate) fn level(name: &'static str, alpha: f64) -> Result<f64> {
    finite(name, alpha)?;
    if alpha > 0.0 && alpha < 1.0 {
        Ok(alpha)
    } else {
        Err(TheoryError::OutOfRange {
            name,
            value: alpha,
            expected: "0 < alpha < 1",
        })
    }
}

/// Returns `n` if it is at least `min`.
pub(crate) fn count_at_least(
    name: &'static str,
    n: u64,
    min: u64,
    expected: &'static str,
) -> Result<u64> {
    if n >= min {
        Ok(n)
    } else {
        Err(TheoryError::CountOutOfRange {
            name,
            value: n,
            expected,
        })
    }
}
