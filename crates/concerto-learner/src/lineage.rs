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
    /// The stored policy a warm-started experiment's initial version is (branch `warm_start`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<WarmSource>,
}

/// Where a warm start's actor came from: a run, a file or an experiment, its version and how many
/// versions ending there were averaged.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WarmSource {
    /// What the user named: a run directory, an exported file, or `experiment:ID`.
    pub source: String,
    /// The version taken (the last of the averaged ones).
    pub version: u64,
    /// Versions averaged, ending at `version` (1 = that version alone).
    pub average: u64,
}

impl std::fmt::Display for WarmSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}@{}", self.source, self.version)?;
        if self.average > 1 {
            write!(f, " (mean of {} versions)", self.average)?;
        }
        Ok(())
    }
}
