//! One RL transition spans from a policy slot to the next policy slot; the classical slot between them
//! is part of the environment (paper §3.2).

use serde::{Deserialize, Serialize};

/// (s, a, r, s', done) plus provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// s: the observation of eqs (95)–(97) in [`crate::ObsLayout`] order.
    pub obs: Vec<f32>,
    /// The policy's action in [−1, 1] (torque = action × torque_scale).
    pub action: Vec<f32>,
    /// −(mean of r = ¼Σ|E_i| over the steps the transition spans): eq (98) with λ = ¼, negated so that
    /// SAC maximises it. Unscaled; the learner applies `reward_scale`.
    pub reward: f32,
    /// s': the observation at the next policy slot.
    pub next_obs: Vec<f32>,
    /// True termination: some |E| passed 90° (§3.5).
    pub done: bool,
    /// The policy version that chose the action.
    pub policy_version: u64,
}
