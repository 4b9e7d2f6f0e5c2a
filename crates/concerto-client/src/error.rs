//! The client's errors.

use tonic::Code;

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("bad client configuration: {0}")]
    Config(String),
    #[error("cannot read {path}: {source}")]
    File {
        path: String,
        source: std::io::Error,
    },
    #[error("bad learner URL `{url}`: {reason}")]
    Url { url: String, reason: String },
    #[error("cannot connect to {url}: {source}")]
    Connect {
        url: String,
        source: tonic::transport::Error,
    },
    /// The learner answered with a gRPC status.
    #[error("{op}: {code:?}: {message}")]
    Rpc {
        op: &'static str,
        code: Code,
        message: String,
    },
    /// The learner sent something that does not fit the protocol.
    #[error("protocol: {0}")]
    Protocol(String),
    #[error("policy: {0}")]
    Policy(#[from] concerto_sac::SacError),
    #[error("no acknowledgement within {0:?}")]
    Timeout(std::time::Duration),
}

impl ClientError {
    pub(crate) fn rpc(op: &'static str, s: tonic::Status) -> Self {
        ClientError::Rpc {
            op,
            code: s.code(),
            message: s.message().to_string(),
        }
    }

    /// The gRPC code, if the learner answered with one.
    pub fn code(&self) -> Option<Code> {
        match self {
            ClientError::Rpc { code, .. } => Some(*code),
            _ => None,
        }
    }

    /// A refusal that retrying cannot fix: unknown experiment, bad input, wrong or missing
    /// credentials, a configuration or file error.
    pub fn is_permanent(&self) -> bool {
        match self {
            ClientError::Rpc { code, .. } => matches!(
                code,
                Code::NotFound
                    | Code::InvalidArgument
                    | Code::Unauthenticated
                    | Code::PermissionDenied
                    | Code::AlreadyExists
                    | Code::FailedPrecondition
                    | Code::Unimplemented
            ),
            ClientError::Config(_) | ClientError::File { .. } | ClientError::Url { .. } => true,
            _ => false,
        }
    }
}
