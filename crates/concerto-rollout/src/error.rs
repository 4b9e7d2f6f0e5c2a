use thiserror::Error;

#[derive(Debug, Error)]
pub enum RolloutError {
    #[error(transparent)]
    Control(#[from] concerto_control::ControlError),
    #[error(transparent)]
    Plant(#[from] concerto_plant::PlantError),
    #[error("invalid rollout setting `{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
}
