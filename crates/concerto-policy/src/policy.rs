//! Inference-only actor on flat weights, plain `f32` loops (no burn, no autodiff, no
//! optimiser). This is the deployed path that rollout workers run between 0.5 ms slots: burn's
//! per-op dispatch costs several µs per op at batch 1, this forward costs about one µs per
//! thousand weights. It computes exactly the burn actor's forward (concerto-sac's `actor.rs`; a
//! unit test there checks agreement to 1e-5, deterministic and stochastic).

use rand::Rng;
use rand_distr::StandardNormal;

use crate::PolicyError;
use crate::error::check_slice;
use crate::spec::{ActorKind, ActorSpec, features_unchecked};

/// A frozen actor.
#[derive(Debug, Clone)]
pub struct Policy {
    spec: ActorSpec,
    weights: Vec<f32>,
    layers: Vec<(usize, usize)>,
    obs_dim: usize,
    max_width: usize,
}

/// `out[j] = b[j] + Σ_i x[i] · W[i·o + j]` for one layer whose flat params start at `w`.
fn dense(w: &[f32], x: &[f32], o: usize, out: &mut [f32]) {
    let i_n = x.len();
    let (wm, b) = w.split_at(i_n * o);
    let out = &mut out[..o];
    out.copy_from_slice(&b[..o]);
    for (xi, row) in x.iter().zip(wm.chunks_exact(o)) {
        for (y, wij) in out.iter_mut().zip(row) {
            *y += xi * wij;
        }
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl Policy {
    /// Builds a policy from `spec` and flat weights (in the flat weight order documented on
    /// [`ActorSpec`]'s module: per layer of [`ActorSpec::layers`], `W [in, out]` row-major, then the bias).
    pub fn from_weights(spec: &ActorSpec, weights: &[f32]) -> Result<Policy, PolicyError> {
        spec.validate()?;
        check_slice("weights", weights, spec.num_params())?;
        let layers = spec.layers();
        let max_width = layers
            .iter()
            .flat_map(|&(i, o)| [i, o])
            .max()
            .unwrap_or(1)
            .max(spec.layout.obs_dim());
        Ok(Policy {
            spec: spec.clone(),
            weights: weights.to_vec(),
            layers,
            obs_dim: spec.layout.obs_dim(),
            max_width,
        })
    }

    /// The architecture.
    pub fn spec(&self) -> &ActorSpec {
        &self.spec
    }

    /// The flat weights.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }

    /// Writes the network head `[mean | raw log σ]` (length `2·act_dim`) into `head`.
    fn head(&self, obs: &[f32], head: &mut [f32]) {
        let mw = self.max_width;
        let mut a = vec![0.0f32; mw];
        let mut b = vec![0.0f32; mw];
        let mut pos = 0;
        let n_layers = self.layers.len();
        match self.spec.kind {
            ActorKind::Mlp => {
                a[..self.obs_dim].copy_from_slice(obs);
                for (l, &(i, o)) in self.layers.iter().enumerate() {
                    let w = &self.weights[pos..pos + i * o + o];
                    pos += i * o + o;
                    if l + 1 == n_layers {
                        dense(w, &a[..i], o, head);
                    } else {
                        dense(w, &a[..i], o, &mut b);
                        b[..o].iter_mut().for_each(|v| *v = v.max(0.0));
                        std::mem::swap(&mut a, &mut b);
                    }
                }
            }
            ActorKind::Concerto => {
                let f = self.spec.layout.feature_dim();
                let h = self.spec.concerto_hidden;
                features_unchecked(&self.spec.layout, obs, &mut a[..f]);
                let (l0, l1) = (self.layers[0], self.layers[1]);
                let w0 = &self.weights[..l0.0 * l0.1 + l0.1];
                pos += w0.len();
                dense(w0, &a[..f], 2 * h, &mut b);
                // gated linear unit: σ(gate) ⊙ value
                for k in 0..h {
                    a[k] = sigmoid(b[k]) * b[h + k];
                }
                let w1 = &self.weights[pos..pos + l1.0 * l1.1 + l1.1];
                pos += w1.len();
                dense(w1, &a[..h], h, &mut b);
                b[..h].iter_mut().for_each(|v| *v = v.max(0.0));
                dense(&self.weights[pos..], &b[..h], 2 * self.spec.act_dim, head);
            }
        }
    }

    /// Action into `out` (length `act_dim`): `tanh(μ)` when `noise` is `None`, else
    /// `tanh(μ + σ ε)` with `ε ~ N(0, I)` drawn from `noise`.
    pub fn act_into<R: Rng + ?Sized>(
        &self,
        obs: &[f32],
        noise: Option<&mut R>,
        out: &mut [f32],
    ) -> Result<(), PolicyError> {
        check_slice("obs", obs, self.obs_dim)?;
        let ad = self.spec.act_dim;
        if out.len() != ad {
            return Err(PolicyError::Length {
                what: "action",
                expected: ad,
                got: out.len(),
            });
        }
        let mut head = vec![0.0f32; 2 * ad];
        self.head(obs, &mut head);
        let (lo, hi) = (self.spec.log_std_min, self.spec.log_std_max);
        match noise {
            None => {
                for (o, m) in out.iter_mut().zip(&head[..ad]) {
                    *o = m.tanh();
                }
            }
            Some(rng) => {
                for k in 0..ad {
                    let log_std = lo + 0.5 * (hi - lo) * (head[ad + k].tanh() + 1.0);
                    let eps: f32 = rng.sample(StandardNormal);
                    out[k] = (head[k] + log_std.exp() * eps).tanh();
                }
            }
        }
        Ok(())
    }

    /// Action for the 4-wing bench. `obs` of the wrong length, an `act_dim` other than 4, or a
    /// non-finite result give the zero action (the PID alone acts) instead of a panic; use
    /// [`Policy::act_into`] to see the error.
    pub fn act(&self, obs: &[f32], noise: Option<&mut impl Rng>) -> [f32; 4] {
        let mut out = [0.0f32; 4];
        if self.spec.act_dim != 4 || self.act_into(obs, noise, &mut out).is_err() {
            return [0.0; 4];
        }
        if out.iter().any(|x| !x.is_finite()) {
            return [0.0; 4];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    use super::*;
    use crate::ObsLayout;

    fn spec(kind: ActorKind) -> ActorSpec {
        ActorSpec {
            layout: ObsLayout::new(2, 2),
            act_dim: 4,
            kind,
            mlp_hidden: vec![16, 16],
            concerto_hidden: 8,
            log_std_min: -5.0,
            log_std_max: 2.0,
        }
    }

    #[test]
    fn acts_in_range_and_deterministically() {
        for kind in [ActorKind::Mlp, ActorKind::Concerto] {
            let s = spec(kind);
            let w = s.init_weights(&mut StdRng::seed_from_u64(1));
            let p = Policy::from_weights(&s, &w).unwrap();
            assert_eq!(p.weights(), &w[..]);
            let obs: Vec<f32> = (0..s.layout.obs_dim()).map(|i| i as f32 * 0.05).collect();
            let a = p.act(&obs, None::<&mut StdRng>);
            assert!(a.iter().all(|v| v.abs() <= 1.0), "{a:?}");
            assert_eq!(a, p.act(&obs, None::<&mut StdRng>));
            let n1 = p.act(&obs, Some(&mut StdRng::seed_from_u64(5)));
            let n2 = p.act(&obs, Some(&mut StdRng::seed_from_u64(5)));
            assert_eq!(n1, n2, "same noise seed, same action");
            assert_ne!(n1, a, "noise moves the action");
        }
    }

    #[test]
    fn bad_input_is_an_error_or_the_zero_action() {
        let s = spec(ActorKind::Concerto);
        let w = s.init_weights(&mut StdRng::seed_from_u64(2));
        assert!(matches!(
            Policy::from_weights(&s, &w[1..]),
            Err(PolicyError::Length {
                what: "weights",
                ..
            })
        ));
        let mut nan = w.clone();
        nan[3] = f32::NAN;
        assert!(matches!(
            Policy::from_weights(&s, &nan),
            Err(PolicyError::NonFinite { index: 3, .. })
        ));
        let p = Policy::from_weights(&s, &w).unwrap();
        assert_eq!(p.act(&[0.0; 3], None::<&mut StdRng>), [0.0; 4]);
        let mut out = [0.0; 4];
        assert!(
            p.act_into(&[0.0; 3], None::<&mut StdRng>, &mut out)
                .is_err()
        );
        let mut short = [0.0; 3];
        let obs = vec![0.0; s.layout.obs_dim()];
        assert!(p.act_into(&obs, None::<&mut StdRng>, &mut short).is_err());
    }
}
