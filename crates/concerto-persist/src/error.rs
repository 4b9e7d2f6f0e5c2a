//! What can go wrong with the files: damage (the bytes are not what was written) or I/O.

use std::path::{Path, PathBuf};

use thiserror::Error;

/// A file whose contents cannot be what this crate wrote: flipped bits, a cut in the middle, a
/// missing file another one lists. Names the file and, where one can be given, the byte offset.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{} is damaged{}: {what}", file.display(), offset.map(|o| format!(" at byte {o}")).unwrap_or_default())]
pub struct Damage {
    pub file: PathBuf,
    pub offset: Option<u64>,
    pub what: String,
}

impl Damage {
    pub fn new(file: &Path, offset: Option<u64>, what: impl Into<String>) -> Damage {
        Damage {
            file: file.to_path_buf(),
            offset,
            what: what.into(),
        }
    }
}

#[derive(Debug, Error)]
pub enum PersistError {
    #[error(transparent)]
    Damage(#[from] Damage),
    #[error("{what} {}: {source}", path.display())]
    Io {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    /// What the files hold does not fit the learner configured to take it (the files are whole).
    #[error("{0}")]
    Learner(#[from] concerto_learner::LearnerError),
    /// The caller asked for something the files cannot do (not damage, not I/O).
    #[error("{0}")]
    Invalid(String),
}

impl PersistError {
    pub fn io(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> PersistError {
        let path = path.to_path_buf();
        move |source| PersistError::Io { what, path, source }
    }

    pub fn damage(&self) -> Option<&Damage> {
        match self {
            PersistError::Damage(d) => Some(d),
            _ => None,
        }
    }
}

/// The damage somewhere in an error's chain of causes, if any (how a caller holding an
/// `anyhow::Error` tells damage from other failures).
pub fn damage_in<'a>(e: &'a (dyn std::error::Error + 'static)) -> Option<&'a Damage> {
    let mut cur = Some(e);
    while let Some(c) = cur {
        if let Some(d) = c.downcast_ref::<Damage>() {
            return Some(d);
        }
        if let Some(PersistError::Damage(d)) = c.downcast_ref::<PersistError>() {
            return Some(d);
        }
        cur = c.source();
    }
    None
}
