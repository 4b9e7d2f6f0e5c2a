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
/// (`rows × act`), and `log π(a|s)` per row.
pub(crate) fn squash(out: &[f32], eps: &[f32], act: usize, range: LogStdRange) -> Squashed {
    let rows = eps.len() / act;
    let half = 0.5 * (range.max - range.min);
    let mut s = Squashed {
        action: Vec::with_capacity(rows * act),
        logp: Vec::with_capacity(rows),
        tanh_raw: Vec::with_capacity(rows * act),
        sigma: Vec::with_capacity(rows * act),
    };
    for (row, e) in out.chunks_exact(2 * act).zip(eps.chunks_exact(act)) {
        let (mean, raw) = row.split_at(act);
        let mut logp = e.iter().map(|e| -0.5 * e * e).sum::<f32>() - HALF_LN_2PI * act as f32;
        for k in 0..act {
            let t = raw[k].tanh();
            let log_std = range.min + half * (t + 1.0);
            let sigma = log_std.exp();
            let a = (mean[k] + sigma * e[k]).tanh();
            logp -= log_std + (1.0 - a * a + TANH_EPS).ln();
            s.action.push(a);
            s.tanh_raw.push(t);
            s.sigma.push(sigma);
        }
        s.logp.push(logp);
    }
    s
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
