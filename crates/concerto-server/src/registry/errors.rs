//! What can go wrong with an experiment's id, creation or restoration, and the gRPC status each
//! answers (one place: [`From<RegistryError> for Status`]).

use concerto_experiment::{SessionError, SpecError};
use thiserror::Error;
use tonic::Status;

use concerto_farm::IdentityError;

/// Longest experiment id (bytes of `[A-Za-z0-9_-]`).
pub const MAX_ID: usize = 128;

#[derive(Debug, Error)]
pub enum RegistryError {
    #[error("the learner is listing its experiments; retry shortly")]
    NotReady,
    #[error(
        "experiment `{0}` is being restored (its checkpoint loaded and its log replayed); retry shortly"
    )]
    Restoring(String),
    #[error("experiment_id is empty")]
    EmptyId,
    #[error("experiment_id is {0} bytes; at most {MAX_ID} of [A-Za-z0-9_-] are accepted")]
    IdTooLong(usize),
    #[error("experiment_id has a character outside [A-Za-z0-9_-] at byte {0}")]
    IdCharacter(usize),
    #[error("no experiment `{0}` on this learner")]
    NotFound(String),
    #[error("experiment `{id}` has failed: {reason}")]
    Failed { id: String, reason: String },
    #[error(
        "experiment `{id}` is damaged and not served: {reason}; `concerto learner repair --data DIR --experiment {id}` says what a repair drops"
    )]
    Damaged { id: String, reason: String },
    #[error("invalid spec: {0}")]
    Invalid(#[from] SpecError),
    /// The warm start's source cannot be read on the learner, or is another network.
    #[error("invalid spec: warm_start: {0}")]
    WarmStart(String),
    #[error("experiment `{0}` exists with another spec")]
    Exists(String),
    #[error(
        "the learner holds {0} experiments, its --max-experiments; no more can be created (delete an experiment's directory, or run another learner)"
    )]
    Full(usize),
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    Internal(String),
}

impl From<RegistryError> for Status {
    fn from(e: RegistryError) -> Status {
        let m = e.to_string();
        match e {
            RegistryError::NotReady
            | RegistryError::Restoring(_)
            | RegistryError::Unavailable(_) => Status::unavailable(m),
            RegistryError::EmptyId
            | RegistryError::IdTooLong(_)
            | RegistryError::IdCharacter(_)
            | RegistryError::Invalid(_)
            | RegistryError::WarmStart(_) => Status::invalid_argument(m),
            RegistryError::NotFound(_) => Status::not_found(m),
            RegistryError::Failed { .. } | RegistryError::Damaged { .. } => {
                Status::failed_precondition(m)
            }
            RegistryError::Exists(_) => Status::already_exists(m),
            RegistryError::Full(_) => Status::resource_exhausted(m),
            RegistryError::Internal(_) => Status::internal(m),
        }
    }
}

/// The status of a registration or batch refused for the worker's identity.
pub fn identity_status(e: &IdentityError) -> Status {
    let m = e.to_string();
    match e {
        IdentityError::BadName(_) => Status::invalid_argument(m),
        IdentityError::TooManyNames | IdentityError::TooManyLeases => Status::resource_exhausted(m),
        IdentityError::Held { .. } => Status::already_exists(m),
        IdentityError::IdOfName { .. }
        | IdentityError::LeaseLost { .. }
        | IdentityError::NotIssued { .. }
        | IdentityError::HeldWithoutLease { .. } => Status::failed_precondition(m),
        IdentityError::Io(_) => Status::unavailable(m),
    }
}

/// The status of a batch the session refused or could not take.
pub fn session_status(e: &SessionError) -> Status {
    match e {
        SessionError::Rejected { .. } => Status::invalid_argument(e.to_string()),
        SessionError::Unavailable(_) => Status::unavailable(e.to_string()),
        SessionError::Failed(_) => Status::failed_precondition(e.to_string()),
    }
}

/// Check an id from a peer without echoing it.
pub fn check_id(id: &str) -> Result<(), RegistryError> {
    if id.is_empty() {
        return Err(RegistryError::EmptyId);
    }
    if id.len() > MAX_ID {
        return Err(RegistryError::IdTooLong(id.len()));
    }
    match id
        .bytes()
        .position(|c| !(c.is_ascii_alphanumeric() || c == b'-' || c == b'_'))
    {
        Some(i) => Err(RegistryError::IdCharacter(i)),
        None => Ok(()),
    }
}
