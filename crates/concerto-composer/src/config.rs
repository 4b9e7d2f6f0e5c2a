//! Configuration of the composer.

use serde::{Deserialize, Serialize};

use crate::ComposerError;

/// Which rule set [`crate::Composer::compose`] applies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ComposerMode {
    /// Algorithm 2 exactly as printed (see docs/composer.md for how its ambiguities are read).
    #[default]
    Faithful,
    /// Algorithm 2 plus one extra rule, checked between lines 10 and 11: if
    /// `V_curr > V_hist · (1 + max_drawdown)` publish `π_hist` ([`crate::Branch::GuardRevert`])
    /// instead of running lines 11–30; lines 31–35 still run. After the k-th consecutive guard
    /// revert, `π_hist` stays published for `min(2^(k−1) − 1, max_guard_hold)` more windows
    /// ([`crate::Branch::GuardHold`]) before SAC's actor is tried again. The learner publishes
    /// only the composer's decisions, and a new best credits the policy that acted in the window
    /// (`π_hist` ← the last published policy). Not in the paper; off by default.
    Guarded,
}

/// Parameters of Algorithm 2 and of how often it runs. Every field has a default, so any subset may
/// be given (`#[serde(default)]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ComposerConfig {
    /// `C_ref` of Algorithm 2 line 10 (`C_sca = C_ref · V_curr / V_last`). The paper gives no value.
    /// Default 1.0: the blend of line 25 then equals `π` exactly when `V_curr = V_last`, so it is
    /// continuous with the accept of line 12, and for `V_curr < V_last` it moves `π` towards
    /// `π_lastup` by the fraction `1 − V_curr/V_last` of the last period's drift `π_last − π_lastup`.
    pub c_ref: f64,
    /// The "near best" factor of Algorithm 2 line 13 (`V_curr < V_hist · 1.05`). Default 1.05.
    pub near_best_factor: f64,
    /// Length of `R_deque` in reward (cost) samples, i.e. `m` of eq 99. Default 1000 RL transitions
    /// (2000 sim steps of 0.5 ms = 1 s, the running-average window of the paper's curves). Used by
    /// [`crate::RewardWindow`]; `compose` itself accepts any non-empty window.
    pub window: usize,
    /// Number of reward samples between two compositions. Default 1000 (= `window`), so consecutive
    /// windows do not overlap and `V_curr` and `V_last` are independent measurements.
    pub period: usize,
    /// Rule set: [`ComposerMode::Faithful`] (default) or [`ComposerMode::Guarded`].
    pub mode: ComposerMode,
    /// Guarded mode only: the largest relative drawdown from the best window mean `V_hist` that is
    /// tolerated before reverting to `π_hist`. Default 0.2 (a window 20 % costlier than the best).
    /// Should exceed `near_best_factor − 1`, otherwise the guard shadows line 13. Ignored in Faithful.
    pub max_drawdown: f64,
    /// Guarded mode only: the longest back-off, in windows, after repeated guard reverts.
    pub max_guard_hold: u32,
}

impl Default for ComposerConfig {
    fn default() -> Self {
        Self {
            c_ref: 1.0,
            near_best_factor: 1.05,
            window: 1000,
            period: 1000,
            mode: ComposerMode::Faithful,
            max_drawdown: 0.2,
            max_guard_hold: 31,
        }
    }
}

impl ComposerConfig {
    /// Checks that every number is usable: `c_ref` finite and > 0, `near_best_factor` finite and
    /// ≥ 1, `window` and `period` ≥ 1, `max_drawdown` finite and ≥ 0.
    pub fn validate(&self) -> Result<(), ComposerError> {
        let bad = |m: String| Err(ComposerError::InvalidConfig(m));
        if !(self.c_ref.is_finite() && self.c_ref > 0.0) {
            return bad(format!("c_ref must be finite and > 0, got {}", self.c_ref));
        }
        if !(self.near_best_factor.is_finite() && self.near_best_factor >= 1.0) {
            return bad(format!(
                "near_best_factor must be finite and >= 1, got {}",
                self.near_best_factor
            ));
        }
        if self.window == 0 || self.period == 0 {
            return bad(format!(
                "window and period must be >= 1, got {} and {}",
                self.window, self.period
            ));
        }
        if !(self.max_drawdown.is_finite() && self.max_drawdown >= 0.0) {
            return bad(format!(
                "max_drawdown must be finite and >= 0, got {}",
                self.max_drawdown
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_faithful() {
        let c = ComposerConfig::default();
        c.validate().expect("valid");
        assert_eq!(c.mode, ComposerMode::Faithful);
        assert_eq!(c.c_ref, 1.0);
        assert_eq!(c.near_best_factor, 1.05);
    }

    #[test]
    fn partial_json_fills_defaults() {
        let c: ComposerConfig =
            serde_json::from_str(r#"{"mode":"guarded","max_drawdown":0.25}"#).expect("parse");
        assert_eq!(c.mode, ComposerMode::Guarded);
        assert_eq!(c.max_drawdown, 0.25);
        assert_eq!(c.window, 1000);
    }

    #[test]
    fn invalid_values_are_rejected() {
        for c in [
            ComposerConfig {
                c_ref: f64::NAN,
                ..Default::default()
            },
            ComposerConfig {
                c_ref: 0.0,
                ..Default::default()
            },
            ComposerConfig {
                near_best_factor: 0.9,
                ..Default::default()
            },
            ComposerConfig {
                window: 0,
                ..Default::default()
            },
            ComposerConfig {
                period: 0,
                ..Default::default()
            },
            ComposerConfig {
                max_drawdown: -1.0,
                ..Default::default()
            },
        ] {
            assert!(matches!(c.validate(), Err(ComposerError::InvalidConfig(_))));
        }
    }
}
