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
    Policy(#[from] concerto_policy::PolicyError),
    #[error("no acknowledgement within {0:?}")]
    Timeout(std::time::Duration),
    /// Worker `worker_id` has used every batch sequence number up to `u64::MAX`: the next batch
    /// cannot be numbered (numbers never wrap: the learner would count a wrapped one as a
    /// duplicate). Upload under a new worker id.
    #[error("worker {worker_id}: batch sequence numbers exhausted (u64::MAX used)")]
    SequenceExhausted { worker_id: u32 },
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

    /// A refusal that retrying cannot fix: unknown experiment or policy (`NOT_FOUND`), bad input
    /// (`INVALID_ARGUMENT`), a state the learner will not leave by itself (`FAILED_PRECONDITION`),
    /// a quota or size limit (`RESOURCE_EXHAUSTED`), wrong or missing credentials
    /// (`UNAUTHENTICATED`, `PERMISSION_DENIED`), an existing experiment (`ALREADY_EXISTS`), a call
    /// the learner does not serve (`UNIMPLEMENTED`); a configuration or file error; exhausted
    /// sequence numbers. Everything else (`UNAVAILABLE`, `DEADLINE_EXCEEDED`, `OUT_OF_RANGE`, …,
    /// a broken connection, a timeout) is a learner that is away: retry with backoff.
    pub fn is_permanent(&self) -> bool {
        match self {
            ClientError::Rpc { code, .. } => is_permanent_code(*code),
            ClientError::Config(_)
            | ClientError::File { .. }
            | ClientError::Url { .. }
            | ClientError::SequenceExhausted { .. } => true,
            _ => false,
        }
    }
}

/// The gRPC codes [`ClientError::is_permanent`] treats as a refusal.
pub(crate) fn is_permanent_code(code: Code) -> bool {
    matches!(
        code,
        Code::NotFound
            | Code::InvalidArgument
            | Code::FailedPrecondition
            | Code::ResourceExhausted
            | Code::Unauthenticated
            | Code::PermissionDenied
            | Code::AlreadyExists
            | Code::Unimplemented
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rpc(code: Code) -> ClientError {
        ClientError::rpc("push", tonic::Status::new(code, "x"))
    }

    #[test]
    fn permanent_codes() {
        for code in [
            Code::ResourceExhausted,
            Code::InvalidArgument,
            Code::FailedPrecondition,
            Code::Unauthenticated,
            Code::PermissionDenied,
            Code::NotFound,
            Code::AlreadyExists,
            Code::Unimplemented,
        ] {
            assert!(rpc(code).is_permanent(), "{code:?}");
        }
        for code in [
            Code::Ok,
            Code::Cancelled,
            Code::Unknown,
            Code::DeadlineExceeded,
            Code::Aborted,
            Code::OutOfRange,
            Code::Internal,
            Code::Unavailable,
            Code::DataLoss,
        ] {
            assert!(!rpc(code).is_permanent(), "{code:?}");
        }
        assert!(ClientError::SequenceExhausted { worker_id: 3 }.is_permanent());
        assert!(ClientError::Config("x".into()).is_permanent());
        assert!(!ClientError::Timeout(std::time::Duration::from_secs(1)).is_permanent());
        assert!(!ClientError::Protocol("x".into()).is_permanent());
    }
}
