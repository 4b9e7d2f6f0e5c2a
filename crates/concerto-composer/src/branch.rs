//! Which rule of Algorithm 2 fired.

use serde::{Deserialize, Serialize};

/// The branch of Algorithm 2 that decided `π_targ`. Serialised (and [`Branch::as_str`]) as stable
/// snake_case names, suitable for metrics labels and lineage records.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Branch {
    /// Algorithm 2 lines 3–8: `V_curr < V_hist`, a new best; `π` becomes `π_targ`, `π_hist`, `π_lastup`.
    NewBest,
    /// Algorithm 2 lines 12–15: better than last period and within the near-best factor (1.05) of the
    /// best; `π` becomes `π_targ` and the new update point `π_lastup`.
    ImprovingNearBest,
    /// Algorithm 2 line 19 (after line 12): better than last period, not near best, slope and
    /// intercept both fell; publish `π`.
    TrendAccept,
    /// Algorithm 2 line 21: better than last period, not near best, slope fell but intercept did
    /// not; publish `π_lastup`.
    TrendRevert,
    /// Algorithm 2 line 25: better than last period, not near best, slope did not fall, intercept
    /// fell; publish `π + π_last·(C_sca − 1) + π_lastup·(1 − C_sca)`.
    Blend,
    /// Algorithm 2 line 27: better than last period, not near best, neither slope nor intercept fell;
    /// publish `π_lastup`. (With equal-length windows and `x = 0..len−1` this cannot happen, since the
    /// window mean is `VI + VS·(len−1)/2`; see docs/composer.md.)
    RevertToLastUpdate,
    /// `V_curr ≥ V_last` (and not a new best): no rule of lines 11–30 fires, so `π_targ` keeps its
    /// previous value and line 32 republishes it; lines 31–35 still record this period.
    Hold,
    /// Guarded mode only (not in the paper): `V_curr > V_hist·(1 + max_drawdown)`; publish `π_hist`.
    GuardRevert,
    /// Guarded mode only (not in the paper): a back-off window after repeated guard reverts; `π_hist`
    /// stays published and Algorithm 2 does not run.
    GuardHold,
}

impl Branch {
    /// Every branch, in the order above.
    pub const ALL: [Branch; 9] = [
        Branch::NewBest,
        Branch::ImprovingNearBest,
        Branch::TrendAccept,
        Branch::TrendRevert,
        Branch::Blend,
        Branch::RevertToLastUpdate,
        Branch::Hold,
        Branch::GuardRevert,
        Branch::GuardHold,
    ];

    /// Stable snake_case name (identical to the serde name).
    pub const fn as_str(self) -> &'static str {
        match self {
            Branch::NewBest => "new_best",
            Branch::ImprovingNearBest => "improving_near_best",
            Branch::TrendAccept => "trend_accept",
            Branch::TrendRevert => "trend_revert",
            Branch::Blend => "blend",
            Branch::RevertToLastUpdate => "revert_to_last_update",
            Branch::Hold => "hold",
            Branch::GuardRevert => "guard_revert",
            Branch::GuardHold => "guard_hold",
        }
    }

    /// The lines of Algorithm 2 this branch stands for (`None` for the non-paper guard).
    pub const fn lines(self) -> Option<&'static str> {
        match self {
            Branch::NewBest => Some("3-8"),
            Branch::ImprovingNearBest => Some("12-15"),
            Branch::TrendAccept => Some("19"),
            Branch::TrendRevert => Some("21"),
            Branch::Blend => Some("25"),
            Branch::RevertToLastUpdate => Some("27"),
            Branch::Hold => Some("31-35"),
            Branch::GuardRevert | Branch::GuardHold => None,
        }
    }

    /// Whether this branch publishes the policy SAC just produced, unchanged.
    pub const fn publishes_new_policy(self) -> bool {
        matches!(
            self,
            Branch::NewBest | Branch::ImprovingNearBest | Branch::TrendAccept
        )
    }
}

impl std::fmt::Display for Branch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn as_str_matches_serde_name() {
        for b in Branch::ALL {
            let json = format!("\"{}\"", b.as_str());
            assert_eq!(serde_json::to_string(&b).expect("serialise"), json, "{b:?}");
            let back: Branch = serde_json::from_str(&json).expect("deserialise");
            assert_eq!(back, b);
            assert_eq!(b.to_string(), b.as_str());
        }
    }

    #[test]
    fn names_are_unique() {
        let mut names: Vec<_> = Branch::ALL.iter().map(|b| b.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), Branch::ALL.len());
    }
}
