//! `N` independent ReLU MLPs evaluated side by side: layer `l` holds the weights of all `N`
//! networks as `[N, in, out]` and their biases as `[N, out]`, row-major host vectors. The twin
//! critics of `E` experiments are one such stack (`N = 2E`), the MLP actors of `E` experiments
//! another (`N = E`).
//!
//! The backward pass is written out (no autodiff graph): for `z_l = a_{l−1} W_l + b_l`,
//! `a_l = relu(z_l)`,
//!
//! * `∂L/∂W_l = a_{l−1}ᵀ ∂L/∂z_l`, `∂L/∂b_l = Σ_batch ∂L/∂z_l`,
//! * `∂L/∂a_{l−1} = ∂L/∂z_l W_lᵀ`, `∂L/∂z_{l−1} = ∂L/∂a_{l−1} ⊙ 1[a_{l−1} > 0]`.
//!
//! Each product is one `gemm` call per network ([`matmul`]); the bias add and the ReLU (forward)
//! and the ReLU mask (backward) are one loop over the product's output, in place.

use super::matmul::{Mat, push_product};

/// The weights of `N` stacked networks, one entry per layer.
#[derive(Clone)]
pub(crate) struct StackedMlp {
    /// Networks on the leading axis.
    pub(crate) n: usize,
    /// Widths `[in, h₀, …, out]`.
    pub(crate) dims: Vec<usize>,
    /// `[N, in, out]` per layer.
    pub(crate) w: Vec<Vec<f32>>,
    /// `[N, out]` per layer.
    pub(crate) b: Vec<Vec<f32>>,
}

/// The input of every layer, kept by [`StackedMlp::forward`] for the backward pass.
pub(crate) struct MlpTape {
    rows: usize,
    inputs: Vec<Vec<f32>>,
}

/// Gradients of stacked layers, same shapes as their weights.
pub(crate) struct LayerGrads {
    pub(crate) w: Vec<Vec<f32>>,
    pub(crate) b: Vec<Vec<f32>>,
}

/// ReLU as burn's flex backend computes it (NaN passes through, `−0` becomes `0`).
#[inline]
pub(crate) fn relu(x: f32) -> f32 {
    if x.is_nan() || x > 0.0 { x } else { 0.0 }
}

/// `x W + b` for each of `n` networks (`x [n, rows, i]`, `w [n, i, o]`, `b [n, o]`; the
/// result `[n, rows, o]`), then `relu` on it if asked, in the same pass over the product.
pub(crate) fn affine(
    x: &[f32],
    w: &[f32],
    b: &[f32],
    n: usize,
    rows: usize,
    (i, o): (usize, usize),
    relu_after: bool,
) -> Vec<f32> {
    let mut out = Vec::with_capacity(n * rows * o);
    for k in 0..n {
        push_product(
            &mut out,
            Mat::rows(&x[k * rows * i..], rows, i),
            Mat::rows(&w[k * i * o..], i, o),
        );
        let out_k = &mut out[k * rows * o..];
        let bias = &b[k * o..(k + 1) * o];
        for row in out_k.chunks_exact_mut(o) {
            for (z, b) in row.iter_mut().zip(bias) {
                let v = *z + b;
                *z = if relu_after { relu(v) } else { v };
            }
        }
    }
    out
}

/// `(∂L/∂W, ∂L/∂b) = (xᵀ dz, Σ_rows dz)` of `n` stacked layers (`x [n, rows, i]`,
/// `dz [n, rows, o]`). The bias sum runs row by row from zero, as burn's did.
pub(crate) fn layer_grads(
    x: &[f32],
    dz: &[f32],
    n: usize,
    rows: usize,
    (i, o): (usize, usize),
) -> (Vec<f32>, Vec<f32>) {
    let mut gw = Vec::with_capacity(n * i * o);
    let mut gb = vec![0.0f32; n * o];
    for k in 0..n {
        let dz_k = &dz[k * rows * o..(k + 1) * rows * o];
        push_product(
            &mut gw,
            Mat::rows(&x[k * rows * i..], rows, i).t(),
            Mat::rows(dz_k, rows, o),
        );
        let gb_k = &mut gb[k * o..(k + 1) * o];
        for row in dz_k.chunks_exact(o) {
            for (s, d) in gb_k.iter_mut().zip(row) {
                *s += d;
            }
        }
    }
    (gw, gb)
}

/// `∂L/∂x = dz Wᵀ` of `n` stacked layers (`dz [n, rows, o]`, `w [n, i, o]`) restricted to the
/// input rows `cols = (start, len)` of `W`, then zeroed where `mask` (the layer's input, a ReLU
/// output) is `≤ 0` if given: `[n, rows, len]`.
pub(crate) fn input_grads(
    dz: &[f32],
    w: &[f32],
    n: usize,
    rows: usize,
    (i, o): (usize, usize),
    (start, len): (usize, usize),
    mask: Option<&[f32]>,
) -> Vec<f32> {
    debug_assert!(
        mask.is_none() || (start, len) == (0, i),
        "a mask covers the whole input"
    );
    let mut dx = Vec::with_capacity(n * rows * len);
    for k in 0..n {
        push_product(
            &mut dx,
            Mat::rows(&dz[k * rows * o..], rows, o),
            Mat::rows(&w[k * i * o..], i, o).row_range(start, len).t(),
        );
        let dx_k = &mut dx[k * rows * len..];
        if let Some(a) = mask {
            // A select, not a conditional store: it vectorises (the branchy form cost a fifth
            // of an update in mispredictions).
            for (d, a) in dx_k.iter_mut().zip(&a[k * rows * i..(k + 1) * rows * i]) {
                *d = if *a <= 0.0 { 0.0 } else { *d };
            }
        }
    }
    dx
}

impl StackedMlp {
    fn layer(&self, l: usize) -> (usize, usize) {
        (self.dims[l], self.dims[l + 1])
    }

    /// Output `[N, rows, out_L]` of `x [N, rows, in]` (ReLU after every layer but the last),
    /// and the tape of the layer inputs.
    pub(crate) fn forward(&self, x: Vec<f32>, rows: usize) -> (Vec<f32>, MlpTape) {
        let last = self.w.len() - 1;
        let mut inputs = Vec::with_capacity(self.w.len());
        let mut a = x;
        for l in 0..self.w.len() {
            let (i, o) = self.layer(l);
            let z = affine(&a, &self.w[l], &self.b[l], self.n, rows, (i, o), l < last);
            inputs.push(std::mem::replace(&mut a, z));
        }
        (a, MlpTape { rows, inputs })
    }

    /// Backward pass from `dout = ∂L/∂output`: the weight gradients (if `weights`) and
    /// `∂L/∂x` restricted to the input columns `cols = (start, len)` (if given).
    pub(crate) fn backward(
        &self,
        tape: &MlpTape,
        dout: Vec<f32>,
        weights: bool,
        cols: Option<(usize, usize)>,
    ) -> (Option<LayerGrads>, Option<Vec<f32>>) {
        let (n, rows) = (self.w.len(), tape.rows);
        let mut gw = Vec::with_capacity(n);
        let mut gb = Vec::with_capacity(n);
        let mut dz = dout;
        let mut dx = None;
        for l in (0..n).rev() {
            let (i, o) = self.layer(l);
            if weights {
                let (w, b) = layer_grads(&tape.inputs[l], &dz, self.n, rows, (i, o));
                gw.push(w);
                gb.push(b);
            }
            if l > 0 {
                let mask = Some(tape.inputs[l].as_slice());
                dz = input_grads(&dz, &self.w[l], self.n, rows, (i, o), (0, i), mask);
            } else if let Some(cols) = cols {
                dx = Some(input_grads(
                    &dz,
                    &self.w[0],
                    self.n,
                    rows,
                    (i, o),
                    cols,
                    None,
                ));
            }
        }
        gw.reverse();
        gb.reverse();
        let grads = weights.then_some(LayerGrads { w: gw, b: gb });
        (grads, dx)
    }
}
