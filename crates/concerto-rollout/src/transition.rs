//! One RL transition spans from a policy slot to the next policy slot; the classical slot between them
//! is part of the environment (paper §3.2).

use serde::{Deserialize, Serialize};

/// (s, a, r, s', done) plus provenance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    pub obs: Vec<f32>,
    /// The policy's action in [−1, 1] (torque = action × torque_scale).
    pub action: Vec<f32>,
    /// −(mean of r = ¼Σ|E_i| over the steps the transition spans): eq (98) with λ = ¼, negated so that
    /// SAC maximises it. Unscaled; the learner applies `reward_scale`.
    pub reward: f32,
    pub next_obs: Vec<f32>,
    /// True termination: some |E| passed 90° (§3.5).
    pub done: bool,
    /// The policy version that chose the action.
    pub policy_version: u64,
}

/// Transitions of one worker in order, with the per-step costs they cover (for reward windows).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TransitionBatch {
    pub worker_id: u32,
    pub transitions: Vec<Transition>,
}
