//! Errors of [`crate::Composer::compose`].
//!
//! Every error is raised before the composer's state is touched: on `Err` nothing is published and the
//! last good policy (and every `V_*`, `VS_*`, `VI_*` of Algorithm 2) is kept exactly as it was.

/// Why a composition step was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ComposerError {
    /// `R_deque` (Algorithm 2 line 1) was empty: its mean is undefined.
    #[error("reward window is empty (Algorithm 2 line 1 needs len(R_deque) > 0)")]
    EmptyWindow,
    /// The actor weight vector `π` was empty.
    #[error("policy weight vector is empty")]
    EmptyWeights,
    /// A reward (cost) sample in the window is NaN or infinite.
    #[error("reward sample {index} is not finite ({value})")]
    NonFiniteReward {
        /// Position in the window.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// A weight of `π` is NaN or infinite.
    #[error("weight {index} of the new policy is not finite ({value})")]
    NonFiniteWeight {
        /// Position in the weight vector.
        index: usize,
        /// The offending value.
        value: f32,
    },
    /// `π` does not have the length of the policies the composer already holds.
    #[error("policy has {got} weights, the composer holds policies of {expected}")]
    WeightLenMismatch {
        /// Length of the stored policies.
        expected: usize,
        /// Length of the policy passed in.
        got: usize,
    },
    /// The window's mean, slope or intercept overflowed (Algorithm 2 lines 1–2).
    #[error(
        "window statistics are not finite (mean {v_curr}, slope {slope}, intercept {intercept})"
    )]
    NonFiniteStatistics {
        /// `V_curr`, line 1.
        v_curr: f64,
        /// `VS_curr`, line 2.
        slope: f64,
        /// `VI_curr`, line 2.
        intercept: f64,
    },
    /// The blend of Algorithm 2 line 25 would produce a non-finite weight.
    #[error("blend (Algorithm 2 line 25) gives a non-finite weight {index} (C_sca = {c_sca})")]
    NonFiniteBlend {
        /// Position in the weight vector.
        index: usize,
        /// The `C_sca` of line 10 that was used.
        c_sca: f64,
    },
    /// A restored state is inconsistent (e.g. `V_hist` set but `π_hist` missing).
    #[error("invalid composer state: {0}")]
    InvalidState(String),
    /// The configuration is unusable (see [`crate::ComposerConfig::validate`]).
    #[error("invalid composer config: {0}")]
    InvalidConfig(String),
}
