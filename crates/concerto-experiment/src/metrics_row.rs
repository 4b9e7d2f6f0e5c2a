//! One row of a run's metrics.csv (written every 1000 env steps by `concerto train`, read back by
//! `concerto report`): the one type both sides use, so a column cannot move under a reader.

use serde::{Deserialize, Serialize};

/// A metrics.csv row. Columns are the field names, in this order ([`MetricsRow::COLUMNS`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MetricsRow {
    /// Env steps so far (summed over benches).
    pub step: u64,
    /// Mean over benches of the running average cost (NaN before the first full window).
    pub avg_reward: f64,
    pub mean_abs_error_deg_1: f64,
    pub mean_abs_error_deg_2: f64,
    pub mean_abs_error_deg_3: f64,
    pub mean_abs_error_deg_4: f64,
    pub terminations: u64,
    /// The last SAC update's losses (empty before the first update).
    pub critic_loss: Option<f32>,
    pub actor_loss: Option<f32>,
    pub alpha: f32,
    pub updates: u64,
    pub policy_version: u64,
    /// Older runs have neither of the last two columns: they read as 0.
    #[serde(default)]
    pub skipped_updates: u64,
    #[serde(default)]
    pub supervisor_overrides: u64,
}

impl MetricsRow {
    /// The header, written before the first row (a run shorter than one row still has it).
    pub const COLUMNS: [&'static str; 14] = [
        "step",
        "avg_reward",
        "mean_abs_error_deg_1",
        "mean_abs_error_deg_2",
        "mean_abs_error_deg_3",
        "mean_abs_error_deg_4",
        "terminations",
        "critic_loss",
        "actor_loss",
        "alpha",
        "updates",
        "policy_version",
        "skipped_updates",
        "supervisor_overrides",
    ];
}
