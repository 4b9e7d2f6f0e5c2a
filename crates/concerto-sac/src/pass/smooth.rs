//! Spatial smoothness of the policy (beyond the paper; CAPS, Mysore et al. 2021, "Regularizing
//! action policies for smooth control with reinforcement learning", their `L_S`): a penalty on how
//! far the deterministic action moves when the measured angles move by a little sensor noise,
//!
//! `L_S = λ_S · E_s[ Σ_k (tanh μ_k(s) − tanh μ_k(s̃))² ]`,  `s̃ = s + δ`, `δ ~ N(0, σ²)` on the
//! measured-angle entries of the observation only (the references and the commanded torques are
//! known exactly on a real bench; docs/robustness.md),
//!
//! added to the actor loss `J_π` of SAC. Its gradient reaches the actor through both `s` (added
//! to the head's `∂L/∂μ` at `s`, `actor_gradients`) and `s̃` (a second forward and backward pass
//! here): `∂L_S/∂μ(s) = 2λ_S (a − ã)(1 − a²)/B`, `∂L_S/∂μ(s̃) = −2λ_S (a − ã)(1 − ã²)/B`.

use burn::tensor::Device;

use super::{ActorNet, host};
use crate::pass::stack::{tensor3, unstack_actor};
use crate::update::Dims;
use crate::{ActorSpec, SacError};

/// The penalty's inputs for a group: per agent its weight `λ_S` (0 = off for that agent) and its
/// perturbation `δ` (`[B, obs]` row-major, zero outside the measured angles; empty when off).
pub(crate) struct Smoothing {
    pub(crate) weight: Vec<f32>,
    pub(crate) delta: Vec<Vec<f32>>,
}

/// What the penalty adds, per agent.
pub(crate) struct SmoothPass {
    /// `L_S`.
    pub(crate) loss: Vec<f32>,
    /// `∂L_S/∂out(s)` in the actor output's layout (`[E, B, 2·act]`, the log σ half zero).
    pub(crate) d_out: Vec<f32>,
    /// `∂L_S/∂φ` through `s̃`, in the flat actor order; empty for an agent with the penalty off.
    pub(crate) grads: Vec<Vec<f32>>,
}

/// `L_S` and its gradients for every agent, given the actor's output `out` at `obs` (host,
/// `[E, B, 2·act]`).
pub(crate) fn spatial_smoothness(
    spec: &ActorSpec,
    actor: &ActorNet,
    obs: &[f32],
    out: &[f32],
    smoothing: &Smoothing,
    dims: &Dims,
    device: &Device,
) -> Result<SmoothPass, SacError> {
    let Dims { b, od, ad } = *dims;
    let e = smoothing.weight.len();
    let mut perturbed = obs.to_vec();
    for (k, delta) in smoothing.delta.iter().enumerate() {
        for (x, d) in perturbed[k * b * od..(k + 1) * b * od]
            .iter_mut()
            .zip(delta)
        {
            *x += d;
        }
    }
    let (out_p, tape) = actor.forward(tensor3(perturbed, [e, b, od], device));
    let out_p = host(out_p)?;
    let mut loss = vec![0.0f32; e];
    let mut d_out = vec![0.0f32; e * b * 2 * ad];
    let mut d_out_p = vec![0.0f32; e * b * 2 * ad];
    for (k, &w) in smoothing.weight.iter().enumerate() {
        if w == 0.0 {
            continue;
        }
        for r in 0..b {
            let row = (k * b + r) * 2 * ad;
            for j in row..row + ad {
                let (a, a_p) = (out[j].tanh(), out_p[j].tanh());
                let diff = a - a_p;
                loss[k] += w * diff * diff;
                let g = 2.0 * w * diff / b as f32;
                d_out[j] = g * (1.0 - a * a);
                d_out_p[j] = -g * (1.0 - a_p * a_p);
            }
        }
        loss[k] /= b as f32;
    }
    let grads = actor.backward(&tape, tensor3(d_out_p, [e, b, 2 * ad], device))?;
    let mut grads = unstack_actor(spec, grads, e)?;
    for (g, &w) in grads.iter_mut().zip(&smoothing.weight) {
        if w == 0.0 {
            g.clear();
        }
    }
    Ok(SmoothPass { loss, d_out, grads })
}
