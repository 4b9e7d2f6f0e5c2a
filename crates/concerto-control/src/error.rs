use concerto_plant::PlantError;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum ControlError {
    #[error(transparent)]
    Plant(#[from] PlantError),
    /// `step` was called after the episode ended (a tracking error passed 90°); reset first.
    #[error("the episode already ended at step {0}; reset the loop before stepping again")]
    EpisodeOver(u64),
    #[error("invalid controller setting `{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
}
