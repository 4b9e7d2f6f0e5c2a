//! The §3.6 Concerto actor of `E` experiments as one graph (docs/actor.md), its backward pass
//! written out. Per experiment:
//!
//! * `f = s F` — the subtraction feature map as one matmul by the constant `F [obs, feat]`
//!   (tensor subtraction; no gradient),
//! * `[p | v] = f W_g + b_g`, `g = σ(p) ⊙ v` — the gated linear layer (tensor multiplication),
//! * `z = relu(g W_m + b_m)`, `out = z W_h + b_h` — mixing layer and Gaussian head.
//!
//! Backward: `∂g = ∂z_m W_mᵀ`, `∂p = ∂g ⊙ v ⊙ σ(p)(1 − σ(p))`, `∂v = ∂g ⊙ σ(p)`.

use burn::tensor::Tensor;
use burn::tensor::activation::{relu, sigmoid};

use super::mlp::{LayerGrads, layer_grads, relu_backward};

/// Weights of `E` Concerto actors: the three trained layers `[E, in, out]` / `[E, 1, out]`
/// (gate/value, mix, head) and the shared feature matrix `[1, obs, feat]`.
#[derive(Clone)]
pub(crate) struct StackedConcerto {
    pub(crate) features: Tensor<3>,
    pub(crate) w: [Tensor<3>; 3],
    pub(crate) b: [Tensor<3>; 3],
    pub(crate) hidden: usize,
}

/// What the backward pass needs of a forward pass.
pub(crate) struct ConcertoTape {
    f: Tensor<3>,
    gate: Tensor<3>,
    value: Tensor<3>,
    g: Tensor<3>,
    z: Tensor<3>,
}

impl StackedConcerto {
    /// Network output `[E, B, 2·act]` of `obs [E, B, obs]`, and its tape.
    pub(crate) fn forward(&self, obs: Tensor<3>) -> (Tensor<3>, ConcertoTape) {
        let h = self.hidden;
        let f = obs.matmul(self.features.clone());
        let gv = f.clone().matmul(self.w[0].clone()) + self.b[0].clone();
        let gate = sigmoid(gv.clone().narrow(2, 0, h));
        let value = gv.narrow(2, h, h);
        let g = gate.clone() * value.clone();
        let z = relu(g.clone().matmul(self.w[1].clone()) + self.b[1].clone());
        let out = z.clone().matmul(self.w[2].clone()) + self.b[2].clone();
        (
            out,
            ConcertoTape {
                f,
                gate,
                value,
                g,
                z,
            },
        )
    }

    /// Weight gradients of the three layers from `dout = ∂L/∂out`.
    pub(crate) fn backward(&self, tape: &ConcertoTape, dout: Tensor<3>) -> LayerGrads {
        let (w_head, b_head) = layer_grads(&tape.z, &dout);
        let dz = relu_backward(dout.matmul(self.w[2].clone().swap_dims(1, 2)), &tape.z);
        let (w_mix, b_mix) = layer_grads(&tape.g, &dz);
        let dg = dz.matmul(self.w[1].clone().swap_dims(1, 2));
        let sig_grad = tape.gate.clone() * tape.gate.clone().neg().add_scalar(1.0);
        let dp = dg.clone() * tape.value.clone() * sig_grad;
        let dv = dg * tape.gate.clone();
        let dgv = Tensor::cat(vec![dp, dv], 2);
        let (w_gv, b_gv) = layer_grads(&tape.f, &dgv);
        LayerGrads {
            w: vec![w_gv, w_mix, w_head],
            b: vec![b_gv, b_mix, b_head],
        }
    }
}
