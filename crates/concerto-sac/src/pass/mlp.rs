//! `N` independent ReLU MLPs evaluated as one graph: layer `l` holds the weights of all `N`
//! networks as `[N, in, out]` and their biases as `[N, 1, out]`, so every layer is one batched
//! matmul and one broadcast add whatever `N` is. The twin critics of `E` experiments are one such
//! stack (`N = 2E`), the MLP actors of `E` experiments another (`N = E`).
//!
//! The backward pass is written out (no autodiff graph): for `z_l = a_{l−1} W_l + b_l`,
//! `a_l = relu(z_l)`,
//!
//! * `∂L/∂W_l = a_{l−1}ᵀ ∂L/∂z_l`, `∂L/∂b_l = Σ_batch ∂L/∂z_l`,
//! * `∂L/∂a_{l−1} = ∂L/∂z_l W_lᵀ`, `∂L/∂z_{l−1} = ∂L/∂a_{l−1} ⊙ 1[a_{l−1} > 0]`.

use burn::tensor::Tensor;
use burn::tensor::activation::relu;

/// The weights of `N` stacked networks, one entry per layer.
#[derive(Clone)]
pub(crate) struct StackedMlp {
    /// `[N, in, out]` per layer.
    pub(crate) w: Vec<Tensor<3>>,
    /// `[N, 1, out]` per layer.
    pub(crate) b: Vec<Tensor<3>>,
}

/// The input of every layer, kept by [`StackedMlp::forward`] for the backward pass.
pub(crate) struct MlpTape {
    inputs: Vec<Tensor<3>>,
}

/// Gradients of a [`StackedMlp`], same shapes as its weights.
pub(crate) struct LayerGrads {
    pub(crate) w: Vec<Tensor<3>>,
    pub(crate) b: Vec<Tensor<3>>,
}

/// `∂L/∂W = aᵀ dz`, `∂L/∂b = Σ_batch dz` of one layer.
pub(crate) fn layer_grads(input: &Tensor<3>, dz: &Tensor<3>) -> (Tensor<3>, Tensor<3>) {
    (
        input.clone().swap_dims(1, 2).matmul(dz.clone()),
        dz.clone().sum_dim(1),
    )
}

/// `∂L/∂z` of a ReLU layer from `∂L/∂a` and its output `a`: `∂L/∂a` zeroed where `a ≤ 0`.
///
/// The extra handle on `da` is deliberate: flex fills a uniquely owned tensor in place with a
/// scalar loop (a fifth of an update), a shared one out of place with its SIMD kernel.
pub(crate) fn relu_backward(da: Tensor<3>, a: &Tensor<3>) -> Tensor<3> {
    let shared = da.clone();
    let dz = da.mask_fill(a.clone().lower_equal_elem(0.0), 0.0);
    drop(shared);
    dz
}

impl StackedMlp {
    /// Output `[N, B, out_L]` of `x [N, B, in]` (ReLU after every layer but the last), and the
    /// tape of the layer inputs.
    pub(crate) fn forward(&self, x: Tensor<3>) -> (Tensor<3>, MlpTape) {
        let last = self.w.len() - 1;
        let mut inputs = Vec::with_capacity(self.w.len());
        let mut a = x;
        for (l, (w, b)) in self.w.iter().zip(&self.b).enumerate() {
            inputs.push(a.clone());
            let z = a.matmul(w.clone()) + b.clone();
            a = if l < last { relu(z) } else { z };
        }
        (a, MlpTape { inputs })
    }

    /// Backward pass from `dout = ∂L/∂output`: the weight gradients (if `weights`) and
    /// `∂L/∂x` restricted to the input columns `cols = (start, len)` (if given).
    pub(crate) fn backward(
        &self,
        tape: &MlpTape,
        dout: Tensor<3>,
        weights: bool,
        cols: Option<(usize, usize)>,
    ) -> (Option<LayerGrads>, Option<Tensor<3>>) {
        let n = self.w.len();
        let mut gw = Vec::with_capacity(n);
        let mut gb = Vec::with_capacity(n);
        let mut dz = dout;
        let mut dx = None;
        for l in (0..n).rev() {
            if weights {
                let (w, b) = layer_grads(&tape.inputs[l], &dz);
                gw.push(w);
                gb.push(b);
            }
            if l > 0 {
                let da = dz.matmul(self.w[l].clone().swap_dims(1, 2));
                dz = relu_backward(da, &tape.inputs[l]);
            } else if let Some((start, len)) = cols {
                let w_in = self.w[0].clone().narrow(1, start, len).swap_dims(1, 2);
                dx = Some(dz.clone().matmul(w_in));
            }
        }
        gw.reverse();
        gb.reverse();
        let grads = weights.then_some(LayerGrads { w: gw, b: gb });
        (grads, dx)
    }
}
