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
}
