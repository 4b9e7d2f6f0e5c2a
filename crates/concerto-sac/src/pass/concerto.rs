//! The §3.6 Concerto actor of `E` experiments side by side (docs/actor.md), its backward pass
//! written out. Per experiment:
//!
//! * `f = s F` — the subtraction feature map as one matmul by the constant `F [obs, feat]`
//!   (tensor subtraction; no gradient),
//! * `[p | v] = f W_g + b_g`, `g = σ(p) ⊙ v` — the gated linear layer (tensor multiplication),
//! * `z = relu(g W_m + b_m)`, `out = z W_h + b_h` — mixing layer and Gaussian head.
//!
//! Backward: `∂g = ∂z_m W_mᵀ`, `∂p = ∂g ⊙ v ⊙ σ(p)(1 − σ(p))`, `∂v = ∂g ⊙ σ(p)`.

use super::matmul::{Mat, push_product};
use super::mlp::{LayerGrads, affine, input_grads, layer_grads};
use super::vmath::exp_all;

/// Weights of `E` Concerto actors: the three trained layers `[E, in, out]` / `[E, out]`
/// (gate/value, mix, head) and the shared feature matrix `[obs, feat]`.
#[derive(Clone)]
pub(crate) struct StackedConcerto {
    pub(crate) e: usize,
    pub(crate) obs: usize,
    pub(crate) feat: usize,
    pub(crate) hidden: usize,
    /// `2·act`.
    pub(crate) out: usize,
    pub(crate) features: Vec<f32>,
    pub(crate) w: [Vec<f32>; 3],
    pub(crate) b: [Vec<f32>; 3],
}

/// What the backward pass needs of a forward pass.
pub(crate) struct ConcertoTape {
    rows: usize,
    f: Vec<f32>,
    /// `[p | v]`, `[E, rows, 2h]`.
    gv: Vec<f32>,
    /// `σ(p)`, `[E, rows, h]`.
    gate: Vec<f32>,
    g: Vec<f32>,
    z: Vec<f32>,
}

/// The logistic function of `x` from `e = exp(−|x|)`, with the values burn's flex backend gives
/// (`1/(1 + e^−x)` for `x ≥ 0`, `e^x/(1 + e^x)` below: no overflow on either side); a select
/// instead of a branch on the sign, which mispredicts on every other unit.
#[inline]
fn logistic(x: f32, e: f32) -> f32 {
    let num = if x >= 0.0 { 1.0 } else { e };
    num / (1.0 + e)
}

impl StackedConcerto {
    /// Network output `[E, rows, 2·act]` of `obs [E, rows, obs]`, and its tape.
    pub(crate) fn forward(&self, obs: &[f32], rows: usize) -> (Vec<f32>, ConcertoTape) {
        let (e, h, hf) = (self.e, self.hidden, self.feat);
        let mut f = Vec::with_capacity(e * rows * hf);
        for k in 0..e {
            push_product(
                &mut f,
                Mat::rows(&obs[k * rows * self.obs..], rows, self.obs),
                Mat::rows(&self.features, self.obs, hf),
            );
        }
        let gv = affine(&f, &self.w[0], &self.b[0], e, rows, (hf, 2 * h), false);
        // σ(p) in two loops: the `exp`s over all of them first (`vmath`), then the divisions
        // and the gate's product, which vectorise.
        let mut gate = Vec::with_capacity(e * rows * h);
        for row in gv.chunks_exact(2 * h) {
            gate.extend(row[..h].iter().map(|p| -p.abs()));
        }
        exp_all(&mut gate);
        let mut g = vec![0.0f32; e * rows * h];
        for ((s, g), row) in gate
            .chunks_exact_mut(h)
            .zip(g.chunks_exact_mut(h))
            .zip(gv.chunks_exact(2 * h))
        {
            let (p, v) = row.split_at(h);
            for (((s, g), p), v) in s.iter_mut().zip(g).zip(p).zip(v) {
                *s = logistic(*p, *s);
                *g = *s * v;
            }
        }
        let z = affine(&g, &self.w[1], &self.b[1], e, rows, (h, h), true);
        let out = affine(&z, &self.w[2], &self.b[2], e, rows, (h, self.out), false);
        let tape = ConcertoTape {
            rows,
            f,
            gv,
            gate,
            g,
            z,
        };
        (out, tape)
    }

    /// Weight gradients of the three layers from `dout = ∂L/∂out`.
    pub(crate) fn backward(&self, tape: &ConcertoTape, dout: &[f32]) -> LayerGrads {
        let (e, h, rows) = (self.e, self.hidden, tape.rows);
        let head = (h, self.out);
        let (w_head, b_head) = layer_grads(&tape.z, dout, e, rows, head);
        let dz = input_grads(dout, &self.w[2], e, rows, head, (0, h), Some(&tape.z));
        let (w_mix, b_mix) = layer_grads(&tape.g, &dz, e, rows, (h, h));
        let dg = input_grads(&dz, &self.w[1], e, rows, (h, h), (0, h), None);
        // [∂p | ∂v] per row, the layout of [p | v].
        let mut dgv = Vec::with_capacity(e * rows * 2 * h);
        for ((dg, gate), gv) in dg
            .chunks_exact(h)
            .zip(tape.gate.chunks_exact(h))
            .zip(tape.gv.chunks_exact(2 * h))
        {
            let value = &gv[h..];
            dgv.extend(
                dg.iter()
                    .zip(gate)
                    .zip(value)
                    .map(|((d, s), v)| d * v * (s * (-s + 1.0))),
            );
            dgv.extend(dg.iter().zip(gate).map(|(d, s)| d * s));
        }
        let (w_gv, b_gv) = layer_grads(&tape.f, &dgv, e, rows, (self.feat, 2 * h));
        LayerGrads {
            w: vec![w_gv, w_mix, w_head],
            b: vec![b_gv, b_mix, b_head],
        }
    }
}
