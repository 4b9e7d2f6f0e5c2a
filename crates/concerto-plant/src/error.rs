use thiserror::Error;

/// Everything that can go wrong when building or stepping the plant.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PlantError {
    /// A parameter or condition field is out of its domain; `field` names it as in the TOML file.
    #[error("invalid value for `{field}`: {value} ({reason})")]
    InvalidParameter {
        field: String,
        value: String,
        reason: std::borrow::Cow<'static, str>,
    },
    /// The state turned non-finite during a step. The episode must stop: NaN never propagates.
    #[error("plant state became non-finite at step {step} (wing {wing})")]
    NonFinite { step: u64, wing: usize },
    /// A condition name that is not one of Table 1's.
    #[error(
        "unknown condition `{0}` (expected 20hz-standard, 40hz-standard, 40hz-maneuvering, 60hz-standard or custom)"
    )]
    UnknownCondition(String),
    /// A perturbation names a parameter that does not exist or is not a number.
    #[error("cannot perturb `{0}`: not a numeric plant parameter")]
    UnknownPerturbation(String),
}

impl PlantError {
    pub(crate) fn invalid(
        field: impl Into<String>,
        value: f64,
        reason: impl Into<std::borrow::Cow<'static, str>>,
    ) -> Self {
        PlantError::InvalidParameter {
            field: field.into(),
            value: format!("{value}"),
            reason: reason.into(),
        }
    }
}
