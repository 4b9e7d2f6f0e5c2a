//! Where a published policy came from.

use serde::{Deserialize, Serialize};

/// Metadata of one published version (stored beside its weights).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lineage {
    pub version: u64,
    /// Versions this one was derived from (empty for the initial policy).
    pub parents: Vec<u64>,
    /// `init`, `sac` (periodic publish of SAC's actor) or the composer branch that fired
    /// (`new_best`, `improving_near_best`, `trend_accept`, `trend_revert`, `blend`,
    /// `revert_to_last_update`, `hold`, `guard_revert`).
    pub branch: String,
    /// Window statistics of the composer decision (mean cost V_curr, fitted slope and intercept).
    pub v_curr: Option<f64>,
    pub slope: Option<f64>,
    pub intercept: Option<f64>,
    pub c_sca: Option<f64>,
    /// Learner step: SAC gradient updates done when the version was published.
    pub learner_updates: u64,
    /// Transitions accepted into replay when the version was published.
    pub transitions: u64,
}
