//! The actor as a burn module with autodiff: tanh-squashed Gaussian policy of SAC, two network
//! kinds (§3.6), laid out exactly as [`ActorSpec`] documents. Compiled for the tests only: it is
//! the reference the written-out backward pass of the update (`pass/`) and the plain-f32
//! [`Policy`](crate::Policy) are checked against.

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor, TensorData};

use crate::{ActorKind, ActorSpec};

pub(crate) use crate::pass::squash::{HALF_LN_2PI, TANH_EPS};

/// Plain ReLU MLP on the raw observation.
#[derive(Module, Debug)]
pub struct MlpNet {
    layers: Vec<Linear>,
    head: Linear,
}

/// The Concerto actor (§3.6, Fig. 7 re-designed; see docs/actor.md): feature map of
/// differences, a gated linear (multiplicative) layer, a ReLU mixing layer, the Gaussian head.
#[derive(Module, Debug)]
pub struct ConcertoNet {
    /// The subtraction feature map as a constant matrix `[obs_dim, F]` (no gradient).
    features: Tensor<2>,
    gate_value: Linear,
    mix: Linear,
    head: Linear,
    hidden: usize,
}

/// Either network.
#[allow(clippy::large_enum_variant)] // one per agent, never moved in a hot loop
#[derive(Module, Debug)]
pub enum ActorNet {
    /// Plain MLP.
    Mlp(MlpNet),
    /// Concerto network.
    Concerto(ConcertoNet),
}

/// Standard normal noise `ε [B, act_dim]` of a reparameterised sample with its constant
/// log-density part `Σ_k (−ε_k²/2) − act_dim·½ log 2π` per row `[B, 1]`, computed on the host
/// (it needs no gradient; two tensor ops fewer per sample).
pub(crate) struct Noise {
    eps: Tensor<2>,
    log_n: Tensor<2>,
}

impl Noise {
    /// `eps` is `rows × act_dim`, row-major.
    pub(crate) fn new(eps: Vec<f32>, rows: usize, act_dim: usize, device: &Device) -> Self {
        let log_n: Vec<f32> = eps
            .chunks_exact(act_dim)
            .map(|r| r.iter().map(|e| -0.5 * e * e).sum::<f32>() - HALF_LN_2PI * act_dim as f32)
            .collect();
        Noise {
            eps: Tensor::from_data(TensorData::new(eps, [rows, act_dim]), device),
            log_n: Tensor::from_data(TensorData::new(log_n, [rows, 1]), device),
        }
    }
}

/// The SAC actor: a network producing `[mean | raw log σ]`, squashed by tanh.
#[derive(Module, Debug)]
pub struct Actor {
    net: ActorNet,
    act_dim: usize,
    log_std_min: f32,
    log_std_max: f32,
}

fn linear(w: &[f32], i: usize, o: usize, device: &Device) -> Linear {
    let (wm, b) = w.split_at(i * o);
    Linear {
        weight: Param::from_data(TensorData::new(wm.to_vec(), [i, o]), device),
        bias: Some(Param::from_data(TensorData::new(b.to_vec(), [o]), device)),
    }
}

impl Actor {
    /// Builds the actor of `spec` from flat weights (`w.len() == spec.num_params()`, checked
    /// by the caller) on `device`.
    pub(crate) fn from_flat(spec: &ActorSpec, w: &[f32], device: &Device) -> Self {
        let mut pos = 0;
        let mut layers: Vec<Linear> = spec
            .layers()
            .into_iter()
            .map(|(i, o)| {
                let l = linear(&w[pos..pos + i * o + o], i, o, device);
                pos += i * o + o;
                l
            })
            .collect();
        let head = layers.pop().expect("at least the head layer");
        let net = match spec.kind {
            ActorKind::Mlp => ActorNet::Mlp(MlpNet { layers, head }),
            ActorKind::Concerto => {
                let mix = layers.pop().expect("mix layer");
                let gate_value = layers.pop().expect("gate/value layer");
                let (d, f) = (spec.layout.obs_dim(), spec.layout.feature_dim());
                let m = concerto_policy::feature_matrix(&spec.layout);
                ActorNet::Concerto(ConcertoNet {
                    features: Tensor::from_data(TensorData::new(m, [d, f]), device),
                    gate_value,
                    mix,
                    head,
                    hidden: spec.concerto_hidden,
                })
            }
        };
        Actor {
            net,
            act_dim: spec.act_dim,
            log_std_min: spec.log_std_min,
            log_std_max: spec.log_std_max,
        }
    }

    /// Network output `[B, 2·act_dim]`.
    fn head_out(&self, obs: Tensor<2>) -> Tensor<2> {
        match &self.net {
            ActorNet::Mlp(net) => {
                let mut x = obs;
                for l in &net.layers {
                    x = relu(l.forward(x));
                }
                net.head.forward(x)
            }
            ActorNet::Concerto(net) => net.forward(obs),
        }
    }

    /// Gaussian parameters `(mean u, log σ)`, each `[B, act_dim]`; log σ is squashed into
    /// `[log_std_min, log_std_max]` by `min + ½(max − min)(tanh(x) + 1)` (CleanRL).
    pub fn gaussian(&self, obs: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let a = self.act_dim;
        let out = self.head_out(obs);
        let mean = out.clone().narrow(1, 0, a);
        let raw = out.narrow(1, a, a);
        let half = 0.5 * (self.log_std_max - self.log_std_min);
        let log_std = raw
            .tanh()
            .mul_scalar(half)
            .add_scalar(self.log_std_min + half);
        (mean, log_std)
    }

    /// Reparameterised sample `a = tanh(μ + σ·ε)` with the caller's `ε ~ N(0, I)`, and its
    /// log-density with the tanh change of variables (SAC paper, appendix C, eq. 21):
    ///
    /// `log π(a|s) = Σ_k [ log N(u_k; μ_k, σ_k) − log(1 − tanh² u_k + 1e-6) ]`,
    /// `log N(u; μ, σ) = −ε²/2 − ½ log 2π − log σ` (since `(u − μ)/σ = ε`; the constant part
    /// comes precomputed in [`Noise`]).
    ///
    /// Returns `(a [B, act_dim], log π [B, 1])`.
    pub fn sample(&self, obs: Tensor<2>, noise: Noise) -> (Tensor<2>, Tensor<2>) {
        let (mean, log_std) = self.gaussian(obs);
        let u = mean + log_std.clone().exp() * noise.eps;
        let a = u.tanh();
        let correction = a.clone().square().neg().add_scalar(1.0 + TANH_EPS).log();
        let logp = noise.log_n - (log_std + correction).sum_dim(1);
        (a, logp)
    }

    /// Deterministic action `tanh(μ)`, `[B, act_dim]` (the deployed path is `Policy`).
    #[cfg(test)]
    pub fn mean_action(&self, obs: Tensor<2>) -> Tensor<2> {
        self.gaussian(obs).0.tanh()
    }
}

impl ConcertoNet {
    /// Feature map (tensor subtraction, see [`crate::concerto_features`], as one matmul
    /// by its constant matrix) → gated linear unit `σ(W_g f) ⊙ (W_v f)` (tensor
    /// multiplication) → ReLU mix → head.
    fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        let h = self.hidden;
        let f = obs.matmul(self.features.clone());
        let gv = self.gate_value.forward(f);
        let gate = sigmoid(gv.clone().narrow(1, 0, h));
        let value = gv.narrow(1, h, h);
        let z = relu(self.mix.forward(gate * value));
        self.head.forward(z)
    }
}
