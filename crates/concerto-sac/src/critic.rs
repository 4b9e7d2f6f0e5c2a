//! Twin Q critics `Q_{θ1}, Q_{θ2}` (clipped double-Q of SAC / TD3) fused into one batched
//! module: every layer holds the two critics' weights stacked as `[2, in, out]`, so one batched
//! matmul evaluates both (half the op count of two separate MLPs). The target copies are the
//! same module on the plain (non-autodiff) device, Polyak-averaged after every update.

use burn::module::{Module, Param};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand::distr::{Distribution, Uniform};

/// Both Q networks: MLP on `[obs, action]` with ReLU hidden layers and a scalar output.
#[derive(Module, Debug)]
pub struct TwinCritic {
    weights: Vec<Param<Tensor<3>>>,
    biases: Vec<Param<Tensor<3>>>,
}

impl TwinCritic {
    /// Fresh critics (torch `nn.Linear` default init, independent per critic).
    pub(crate) fn new(
        in_dim: usize,
        hidden: &[usize],
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let mut dims = vec![in_dim];
        dims.extend_from_slice(hidden);
        dims.push(1);
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        for l in 0..dims.len() - 1 {
            let (i, o) = (dims[l], dims[l + 1]);
            let bound = 1.0 / (i as f32).sqrt();
            let u = Uniform::new_inclusive(-bound, bound).expect("finite bound");
            let mut w = Vec::with_capacity(2 * i * o);
            let mut b = Vec::with_capacity(2 * o);
            for _ in 0..2 {
                w.extend((0..i * o).map(|_| u.sample(rng)));
                b.extend((0..o).map(|_| u.sample(rng)));
            }
            weights.push(Param::from_data(TensorData::new(w, [2, i, o]), device));
            biases.push(Param::from_data(TensorData::new(b, [2, 1, o]), device));
        }
        Self { weights, biases }
    }

    /// `[Q₁; Q₂]` of `(obs [B, obs_dim], act [B, act_dim])`, shape `[2, B, 1]`.
    pub fn forward(&self, obs: Tensor<2>, act: Tensor<2>) -> Tensor<3> {
        let x = Tensor::cat(vec![obs, act], 1);
        let mut x: Tensor<3> = x.unsqueeze_dim::<3>(0).repeat_dim(0, 2);
        let last = self.weights.len() - 1;
        for (l, (w, b)) in self.weights.iter().zip(&self.biases).enumerate() {
            x = x.matmul(w.val()) + b.val();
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

    /// Polyak averaging of a target copy (SAC: `θ̄ ← τ θ + (1 − τ) θ̄`), `self` being the
    /// target on the plain device and `online` the trained critics (autodiff device).
    pub(crate) fn polyak(self, online: &TwinCritic, tau: f32) -> TwinCritic {
        let mix = |t: Vec<Param<Tensor<3>>>, o: &[Param<Tensor<3>>]| {
            t.into_iter()
                .zip(o)
                .map(|(t, o)| {
                    let src = o.val().inner();
                    t.map(|v| v.mul_scalar(1.0 - tau) + src.mul_scalar(tau))
                })
                .collect()
        };
        TwinCritic {
            weights: mix(self.weights, &online.weights),
            biases: mix(self.biases, &online.biases),
        }
    }
}
