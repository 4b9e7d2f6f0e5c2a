//! What can stop the learner or one of its experiments. Damage stays findable in the chain of
//! sources (`concerto_persist::damage_in`), which is how the registry tells a `damaged`
//! experiment from a `failed` one.

use std::path::PathBuf;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum ServerError {
    #[error("{what} {}: {source}", path.display())]
    Io {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot bind {what} {addr}: {source}")]
    Bind {
        what: &'static str,
        addr: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error("{0}")]
    Persist(#[from] concerto_persist::PersistError),
    #[error("{0}")]
    Store(#[from] concerto_store::StoreError),
    #[error("{0}")]
    Session(#[from] concerto_experiment::SessionError),
    #[error("{0}")]
    WarmStart(#[from] concerto_experiment::WarmStartError),
    #[error("the metrics registry: {0}")]
    Metrics(#[from] prometheus::Error),
    #[error("TLS certificate or key: {0}")]
    Tls(#[from] tonic::transport::Error),
    #[error("the token file: {0}")]
    Token(#[from] concerto_client::ClientError),
    #[error("restoring the checkpoint: {0}")]
    Restore(#[source] Box<ServerError>),
    /// A task of the learner ended without its answer (it panicked or was cancelled).
    #[error("{0}")]
    Task(#[from] tokio::task::JoinError),
    #[error("encoding JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("server reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("cannot start the thread of experiment `{id}`: {source}")]
    Thread { id: String, source: std::io::Error },
    #[error("{0}")]
    Invalid(String),
}

impl From<concerto_persist::Damage> for ServerError {
    fn from(d: concerto_persist::Damage) -> Self {
        ServerError::Persist(d.into())
    }
}

impl ServerError {
    pub(crate) fn io(
        what: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| ServerError::Io { what, path, source }
    }
}

pub type Result<T, E = ServerError> = std::result::Result<T, E>;
