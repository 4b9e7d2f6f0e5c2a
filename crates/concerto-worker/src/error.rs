//! What can stop a worker.

use std::path::PathBuf;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum WorkerError {
    /// What the worker was asked is not possible (its options, or the experiment it was sent
    /// to does not fit them).
    #[error("{0}")]
    Invalid(String),
    /// The learner answered with something this worker cannot fly.
    #[error("the learner's experiment spec: {0}")]
    Spec(String),
    #[error("learner {learner}, {who}: {source}")]
    Learner {
        learner: String,
        who: String,
        source: concerto_client::ClientError,
    },
    #[error("no policy from the learner: {0}")]
    NoPolicy(concerto_client::ClientError),
    #[error("upload: {0}")]
    Upload(concerto_client::ClientError),
    #[error("{what} {}: {source}", path.display())]
    Io {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("--metrics {addr}: {source}")]
    Bind {
        addr: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error("{0}")]
    Rollout(#[from] concerto_rollout::RolloutError),
    #[error("{0}")]
    Policy(#[from] concerto_policy::PolicyError),
    #[error("encoding JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("the worker's runtime or bench thread: {0}")]
    Runtime(#[from] std::io::Error),
    #[error("bench thread panicked")]
    BenchPanicked,
}

impl WorkerError {
    pub(crate) fn io(
        what: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| WorkerError::Io { what, path, source }
    }
}

pub type Result<T, E = WorkerError> = std::result::Result<T, E>;
