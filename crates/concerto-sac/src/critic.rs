//! Twin Q critics `Q_{θ1}, Q_{θ2}` (clipped double-Q of SAC / TD3) fused into one module:
//! the first layer of both critics is one `[in, 2·h₀]` matrix (one GEMM on the shared input
//! `[obs, action]`), the following layers hold the two critics' weights stacked as
//! `[2, in, out]` (one batched GEMM for both). The target copies are the same module on the
//! plain (non-autodiff) device, Polyak-averaged after every update.
//!
//! Flat order (visit order): `w_first [in, 2h₀]` (columns `0..h₀` critic 1, `h₀..2h₀`
//! critic 2), `b_first [2h₀]`, then every stacked weight `[2, in, out]`, then every stacked
//! bias `[2, 1, out]`.

use burn::module::{Module, Param};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand::distr::{Distribution, Uniform};

/// Both Q networks: MLP on `[obs, action]` with ReLU hidden layers and a scalar output.
#[derive(Module, Debug)]
pub struct TwinCritic {
    w_first: Param<Tensor<2>>,
    b_first: Param<Tensor<1>>,
    weights: Vec<Param<Tensor<3>>>,
    biases: Vec<Param<Tensor<3>>>,
}

fn uniform(fan_in: usize) -> Uniform<f32> {
    let bound = 1.0 / (fan_in as f32).sqrt();
    Uniform::new_inclusive(-bound, bound).expect("finite bound")
}

impl TwinCritic {
    /// Fresh critics (torch `nn.Linear` default init `U(±1/√in)`, independent per critic).
    /// `hidden` must be non-empty (checked by `SacConfig::validate`).
    pub(crate) fn new(
        in_dim: usize,
        hidden: &[usize],
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let h0 = hidden[0];
        let u = uniform(in_dim);
        let w: Vec<f32> = (0..in_dim * 2 * h0).map(|_| u.sample(rng)).collect();
        let b: Vec<f32> = (0..2 * h0).map(|_| u.sample(rng)).collect();
        let w_first = Param::from_data(TensorData::new(w, [in_dim, 2 * h0]), device);
        let b_first = Param::from_data(TensorData::new(b, [2 * h0]), device);
        let mut dims = hidden.to_vec();
        dims.push(1);
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        for l in 0..dims.len() - 1 {
            let (i, o) = (dims[l], dims[l + 1]);
            let u = uniform(i);
            let w: Vec<f32> = (0..2 * i * o).map(|_| u.sample(rng)).collect();
            let b: Vec<f32> = (0..2 * o).map(|_| u.sample(rng)).collect();
            weights.push(Param::from_data(TensorData::new(w, [2, i, o]), device));
            biases.push(Param::from_data(TensorData::new(b, [2, 1, o]), device));
        }
        Self {
            w_first,
            b_first,
            weights,
            biases,
        }
    }

    /// `[Q₁; Q₂]` of `(obs [B, obs_dim], act [B, act_dim])`, shape `[2, B, 1]`.
    pub fn forward(&self, obs: Tensor<2>, act: Tensor<2>) -> Tensor<3> {
        let x = Tensor::cat(vec![obs, act], 1);
        let [b, _] = x.dims();
        let h = self.b_first.dims()[0] / 2;
        let x = relu(x.matmul(self.w_first.val()) + self.b_first.val().unsqueeze_dim::<2>(0));
        // [B, 2h] → [B, 2, h] → [2, B, h]: critic k's hidden units in slice k.
        let mut x: Tensor<3> = x.reshape([b, 2, h]).swap_dims(0, 1);
        let last = self.weights.len() - 1;
        for (l, (w, bias)) in self.weights.iter().zip(&self.biases).enumerate() {
            x = x.matmul(w.val()) + bias.val();
            if l < last {
                x = relu(x);
            }
        }
        x
    }

    /// `min(Q₁, Q₂)`, shape `[B, 1]` (clipped double-Q).
    pub fn min_q(&self, obs: Tensor<2>, act: Tensor<2>) -> Tensor<2> {
        let q = self.forward(obs, act);
        let [_, b, _] = q.dims();
        q.min_dim(0).reshape([b, 1])
    }
}
