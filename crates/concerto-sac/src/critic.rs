//! Twin Q critics `Q_{θ1}, Q_{θ2}` (clipped double-Q of SAC / TD3): ReLU MLPs on `[obs, action]`
//! with a scalar output.
//!
//! Flat order (the checkpoint format): `w_first [in, 2h₀]` (columns `0..h₀` critic 1,
//! `h₀..2h₀` critic 2), `b_first [2h₀]`, then every stacked weight `[2, in, out]`, then every
//! stacked bias `[2, 1, out]`. [`init_critic`] makes fresh weights in that order; the update
//! (`pass/`) stacks them per network. [`TwinCritic`], the same critics as a burn module with
//! autodiff, is the tests' reference for the written-out backward pass.

#[cfg(test)]
use burn::module::{Module, Param};
#[cfg(test)]
use burn::tensor::activation::relu;
#[cfg(test)]
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand::distr::{Distribution, Uniform};

/// Fresh twin critics in flat order (torch `nn.Linear` default init `U(±1/√in)`, independent per
/// critic), drawn in the order `w_first, b_first`, then per layer its weight and bias.
/// `hidden` must be non-empty (checked by `SacConfig::validate`).
pub(crate) fn init_critic(in_dim: usize, hidden: &[usize], rng: &mut impl Rng) -> Vec<f32> {
    let mut draw = |n: usize, fan_in: usize| -> Vec<f32> {
        let u = uniform(fan_in);
        (0..n).map(|_| u.sample(rng)).collect()
    };
    let h0 = hidden[0];
    let mut flat = draw(in_dim * 2 * h0, in_dim);
    flat.extend(draw(2 * h0, in_dim));
    let mut dims = hidden.to_vec();
    dims.push(1);
    let mut biases = Vec::new();
    for l in 0..dims.len() - 1 {
        let (i, o) = (dims[l], dims[l + 1]);
        flat.extend(draw(2 * i * o, i));
        biases.extend(draw(2 * o, i));
    }
    flat.extend(biases);
    flat
}

/// Both Q networks as one burn module (first layer one `[in, 2h₀]` GEMM, later layers `[2, in,
/// out]` batched), autodiff: the reference of the tests.
#[cfg(test)]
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

#[cfg(test)]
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
