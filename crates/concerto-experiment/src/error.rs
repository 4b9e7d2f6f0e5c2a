use thiserror::Error;

/// A spec that cannot be run, naming the field (`preset`, `config_toml [sac]`, `condition`, ...).
/// Messages never contain a path of the machine that resolved the spec.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{field}: {reason}")]
pub struct SpecError {
    pub field: String,
    pub reason: String,
}

impl SpecError {
    pub fn new(field: impl Into<String>, reason: impl std::fmt::Display) -> Self {
        SpecError {
            field: field.into(),
            reason: reason.to_string(),
        }
    }
}
