//! The one error type of the core. Every fallible public function returns
//! [`Result`]; nothing in the core panics on user input. The Python bindings map
//! every variant to `ValueError` with the message below.

use std::fmt;

/// Why a request was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A parameter outside its allowed range (or not finite).
    #[error("{name} = {value} is invalid: {allowed}")]
    InvalidParameter {
        /// The parameter, as the user spelled it (e.g. `m`, `dt`, `disturbance[1].std`).
        name: String,
        /// The offending value, formatted.
        value: String,
        /// The allowed range or set, in words.
        allowed: String,
    },
    /// An array of the wrong length or shape.
    #[error("{name} has the wrong shape: expected {expected}, got {got}")]
    Shape {
        /// What was passed.
        name: String,
        /// The shape that was expected.
        expected: String,
        /// The shape that was given.
        got: String,
    },
    /// A name that is not known (parameter, disturbance kind, key ...).
    #[error("unknown {what} {name:?}: expected one of {allowed}")]
    Unknown {
        /// What kind of name (e.g. "disturbance kind").
        what: String,
        /// The unknown name.
        name: String,
        /// The known names.
        allowed: String,
    },
    /// A controller design that has no solution (e.g. an unstabilizable LQR problem).
    #[error("{what} failed: {why}")]
    Design {
        /// What was being designed (e.g. "LQR gain (Q, R)").
        what: String,
        /// Why it failed.
        why: String,
    },
    /// Data that cannot be decoded (e.g. a corrupted pickle state).
    #[error("invalid state data: {0}")]
    State(String),
}

/// `Result` with the core's [`Error`].
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An [`Error::InvalidParameter`] for a numeric value.
    pub fn param(name: impl Into<String>, value: impl fmt::Display, allowed: impl Into<String>) -> Self {
        Error::InvalidParameter {
            name: name.into(),
            value: value.to_string(),
            allowed: allowed.into(),
        }
    }
}

/// `Ok(v)` when `v` is finite, else an [`Error::InvalidParameter`].
pub fn finite(name: &str, v: f64) -> Result<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(Error::param(name, v, "must be a finite number"))
    }
}

/// `Ok(v)` when `v` is finite and `> 0`.
pub fn positive(name: &str, v: f64) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(Error::param(name, v, "must be finite and > 0"))
    }
}

/// `Ok(v)` when `v` is finite and `>= 0`.
pub fn non_negative(name: &str, v: f64) -> Result<f64> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(Error::param(name, v, "must be finite and >= 0"))
    }
}
