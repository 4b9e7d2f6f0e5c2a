//! Typed errors of the learning core. Nothing in this crate panics on caller-provided data.

use concerto_policy::PolicyError;
use thiserror::Error;

/// Every failure the SAC core can report to its caller.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SacError {
    /// A slice handed in has the wrong length.
    #[error("{what}: expected length {expected}, got {got}")]
    Length {
        /// Which argument was wrong (`"obs"`, `"action"`, `"weights"`, ...).
        what: &'static str,
        /// Length the agent was built for.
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
    /// The configuration (or the layout / action size given with it) is unusable.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// `preset(name)` was called with an unknown name.
    #[error("unknown preset `{0}` (known: \"default\", \"paper\")")]
    UnknownPreset(String),
    /// `update()` was called before the replay buffer held enough transitions.
    #[error("not ready to update: {have} transitions stored, {need} needed")]
    NotReady {
        /// Transitions currently in the buffer.
        have: usize,
        /// `max(learning_starts, batch_size)`.
        need: usize,
    },
    /// A checkpoint or replay export could not be decoded.
    #[error("bad checkpoint: {0}")]
    Checkpoint(String),
    /// The update produced a non-finite loss or gradient (divergence); the step it would have
    /// poisoned was not applied (see `Sac::update`).
    #[error("training diverged: {0}")]
    Diverged(String),
    /// A broken invariant of the update (a bug: shapes and groups are checked before it runs).
    #[error("internal error of the update: {0}")]
    Internal(String),
}

/// The length / finiteness check of every slice handed in (one implementation, concerto-policy's).
pub(crate) use concerto_policy::check_slice;

/// The policy crate's errors keep their meaning: a bad length is [`SacError::Length`], a NaN
/// [`SacError::NonFinite`], a bad spec or layout [`SacError::Config`].
impl From<PolicyError> for SacError {
    fn from(e: PolicyError) -> Self {
        match e {
            PolicyError::Length {
                what,
                expected,
                got,
            } => SacError::Length {
                what,
                expected,
                got,
            },
            PolicyError::NonFinite { what, index } => SacError::NonFinite { what, index },
            PolicyError::Config(m) => SacError::Config(m),
            // Not produced on any path of this crate (flat batches are the learner's).
            e @ PolicyError::BadTransition { .. } => SacError::Config(e.to_string()),
        }
    }
}
