//! Typed errors of the policy crate. Nothing here panics on caller-provided (or peer-provided)
//! data: a bad spec, a weight vector of the wrong length or a malformed batch is an error value.

use thiserror::Error;

/// Every failure the policy crate can report to its caller.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PolicyError {
    /// A slice handed in has the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    Length {
        /// Which argument was wrong (`"obs"`, `"action"`, `"weights"`, ...).
        what: &'static str,
        /// Length the actor (or layout) was built for.
        expected: usize,
        /// Length received.
        got: usize,
    },
    /// A value handed in is NaN or infinite.
    #[error("{what}: non-finite value at index {index}")]
    NonFinite {
        /// Which argument held the value.
        what: &'static str,
        /// Position of the first offending element.
        index: usize,
    },
    /// The actor spec, the observation layout or a batching setting is unusable.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A transition of a flat batch is malformed (see [`crate::FlatBatch::validate`]).
    #[error("transition {index} rejected: {reason}")]
    BadTransition {
        /// Row of the first offending transition (0 for a batch whose shape is wrong).
        index: usize,
        /// What is wrong with it.
        reason: String,
    },
}

/// Returns an error if `v.len() != expected` or any element is not finite.
pub fn check_slice(what: &'static str, v: &[f32], expected: usize) -> Result<(), PolicyError> {
    if v.len() != expected {
        return Err(PolicyError::Length {
            what,
            expected,
            got: v.len(),
        });
    }
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(PolicyError::NonFinite { what, index }),
        None => Ok(()),
    }
}
