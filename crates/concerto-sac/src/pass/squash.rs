//! The tanh-squashed Gaussian head of the SAC actor on the host, forward and backward, for
//! `rows` rows of `act` actions (the network's output `[mean | raw log σ]` per row). It is
//! a few floats per row: one host pass over the rows.
//!
//! Forward (SAC appendix C, eq. 21; CleanRL's log σ squashing):
//!
//! * `log σ = min + ½(max − min)(tanh(raw) + 1)`, `u = μ + σ ε`, `a = tanh(u)`,
//! * `log π(a|s) = Σ_k [−ε_k²/2 − ½ log 2π − log σ_k − log(1 − a_k² + 1e-6)]`
//!   (since `(u − μ)/σ = ε`).
//!
//! Backward from `∂L/∂a` and `∂L/∂log π` (one scalar per row):
//!
//! * `∂L/∂u = (∂L/∂a + ∂L/∂log π · 2a/(1 − a² + 1e-6)) (1 − a²)`,
//! * `∂L/∂μ = ∂L/∂u`, `∂L/∂log σ = ∂L/∂u · σ ε − ∂L/∂log π`,
//! * `∂L/∂raw = ∂L/∂log σ · ½(max − min)(1 − tanh²(raw))`.

use super::vmath::{exp_all, ln_all, tanh_all};

/// `½·ln(2π)`.
pub(crate) const HALF_LN_2PI: f32 = 0.918_938_5;
/// ε inside `log(1 − tanh²u + ε)` of the squashing correction.
pub(crate) const TANH_EPS: f32 = 1e-6;

/// Bounds of log σ.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LogStdRange {
    pub(crate) min: f32,
    pub(crate) max: f32,
}

impl LogStdRange {
    pub(crate) fn of(spec: &crate::ActorSpec) -> Self {
        LogStdRange {
            min: spec.log_std_min,
            max: spec.log_std_max,
        }
    }
}

/// A squashed sample and what its backward pass needs (row-major, `act` per row).
#[derive(Debug, Default)]
pub(crate) struct Squashed {
    pub(crate) action: Vec<f32>,
    pub(crate) logp: Vec<f32>,
    tanh_raw: Vec<f32>,
    sigma: Vec<f32>,
}

/// Samples `a = tanh(μ + σ ε)` for every row of `out` (`rows × 2·act`) with the caller's `ε`
/// (`rows × act`), and `log π(a|s)` per row. Each transcendental runs over all the rows at once
/// ([`vmath`](super::vmath)).
pub(crate) fn squash(out: &[f32], eps: &[f32], act: usize, range: LogStdRange) -> Squashed {
    let half = 0.5 * (range.max - range.min);
    let n = eps.len();
    let (mut mean, mut tanh_raw) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for row in out.chunks_exact(2 * act) {
        mean.extend_from_slice(&row[..act]);
        tanh_raw.extend_from_slice(&row[act..]);
    }
    tanh_all(&mut tanh_raw);
    let log_std: Vec<f32> = tanh_raw
        .iter()
        .map(|t| range.min + half * (t + 1.0))
        .collect();
    let mut sigma = log_std.clone();
    exp_all(&mut sigma);
    let mut action: Vec<f32> = mean
        .iter()
        .zip(&sigma)
        .zip(eps)
        .map(|((mean, sigma), e)| mean + sigma * e)
        .collect();
    tanh_all(&mut action);
    let mut log_corr: Vec<f32> = action.iter().map(|a| 1.0 - a * a + TANH_EPS).collect();
    ln_all(&mut log_corr);
    let logp = eps
        .chunks_exact(act)
        .zip(log_std.chunks_exact(act).zip(log_corr.chunks_exact(act)))
        .map(|(e, (log_std, log_corr))| {
            let mut logp = e.iter().map(|e| -0.5 * e * e).sum::<f32>() - HALF_LN_2PI * act as f32;
            for (s, c) in log_std.iter().zip(log_corr) {
                logp -= s + c;
            }
            logp
        })
        .collect();
    Squashed {
        action,
        logp,
        tanh_raw,
        sigma,
    }
}

/// `∂L/∂out` (`rows × 2·act`) from `∂L/∂a` (`rows × act`) and `∂L/∂log π` (the same for every row).
pub(crate) fn squash_backward(
    s: &Squashed,
    eps: &[f32],
    d_action: &[f32],
    d_logp: f32,
    act: usize,
    range: LogStdRange,
) -> Vec<f32> {
    let half = 0.5 * (range.max - range.min);
    let mut out = vec![0.0f32; 2 * s.action.len()];
    for (i, &a) in s.action.iter().enumerate() {
        let (row, k) = (i / act, i % act);
        let one_minus = 1.0 - a * a;
        let du = (d_action[i] + d_logp * 2.0 * a / (one_minus + TANH_EPS)) * one_minus;
        let d_log_std = du * s.sigma[i] * eps[i] - d_logp;
        let t = s.tanh_raw[i];
        out[row * 2 * act + k] = du;
        out[row * 2 * act + act + k] = d_log_std * half * (1.0 - t * t);
    }
    out
}
