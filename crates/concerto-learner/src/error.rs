use thiserror::Error;

#[derive(Debug, Error)]
pub enum LearnerError {
    #[error(transparent)]
    Sac(#[from] concerto_sac::SacError),
    #[error(transparent)]
    Composer(#[from] concerto_composer::ComposerError),
    /// A transition in a batch is malformed; nothing of the batch was stored.
    #[error("transition {index} rejected: {reason}")]
    BadTransition { index: usize, reason: String },
    /// A call out of order (e.g. a warm start after the first publication).
    #[error("{0}")]
    Invalid(String),
}

/// A malformed transition stays [`LearnerError::BadTransition`]; the policy crate's shape and
/// configuration errors are SAC's.
impl From<concerto_policy::PolicyError> for LearnerError {
    fn from(e: concerto_policy::PolicyError) -> Self {
        match e {
            concerto_policy::PolicyError::BadTransition { index, reason } => {
                LearnerError::BadTransition { index, reason }
            }
            other => LearnerError::Sac(other.into()),
        }
    }
}
