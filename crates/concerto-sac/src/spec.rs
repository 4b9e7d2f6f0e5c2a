//! Architecture description shared by the burn actor (training path, `actor.rs`) and the
//! plain-f32 [`Policy`](crate::Policy) (deployed inference path): layer shapes, the flat weight
//! order, weight initialisation and the Concerto feature map (ConcertoRL §3.6).
//!
//! **Flat weight order** (what `Sac::actor_weights` returns and `Policy::from_weights` takes):
//! the layers of [`ActorSpec::layers`] in order; for each layer its weight matrix
//! `[in, out]` row-major (`W[i·out + j]` maps input `i` to output `j`), then its bias `[out]`.
//! The last layer (the head) has `2·act_dim` outputs: columns `0..act_dim` are the Gaussian
//! mean, columns `act_dim..2·act_dim` the raw log-σ (squashed into `[log_std_min, log_std_max]`).

use rand::Rng;
use rand::distr::{Distribution, Uniform};
use serde::{Deserialize, Serialize};

use crate::SacError;
use crate::config::ActorKind;
use crate::layout::ObsLayout;

/// Everything needed to rebuild an actor from its flat weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorSpec {
    /// Observation layout (§3.4).
    pub layout: ObsLayout,
    /// Number of actions (4 on the bench).
    pub act_dim: usize,
    /// Network kind.
    pub kind: ActorKind,
    /// Hidden widths of the `Mlp` kind.
    pub mlp_hidden: Vec<usize>,
    /// Width `H` of the `Concerto` kind.
    pub concerto_hidden: usize,
    /// Lower log-σ bound.
    pub log_std_min: f32,
    /// Upper log-σ bound.
    pub log_std_max: f32,
}

impl ActorSpec {
    /// Checks the spec is buildable.
    pub fn validate(&self) -> Result<(), SacError> {
        self.layout.validate()?;
        if self.act_dim == 0 {
            return Err(SacError::Config("act_dim must be >= 1".into()));
        }
        if self.kind == ActorKind::Mlp
            && (self.mlp_hidden.is_empty() || self.mlp_hidden.contains(&0))
        {
            return Err(SacError::Config(
                "mlp_hidden must be non-empty, widths >= 1".into(),
            ));
        }
        if self.kind == ActorKind::Concerto && self.concerto_hidden == 0 {
            return Err(SacError::Config("concerto_hidden must be >= 1".into()));
        }
        if self.log_std_min.partial_cmp(&self.log_std_max) != Some(std::cmp::Ordering::Less) {
            return Err(SacError::Config("log_std_min must be < log_std_max".into()));
        }
        Ok(())
    }

    /// `(in, out)` of every linear layer, in flat-weight order.
    ///
    /// * `Mlp`: `obs_dim → h₀ → … → h_k → 2·act_dim`.
    /// * `Concerto`: `F → 2H` (gate | value), `H → H` (mix), `H → 2·act_dim` (head), with
    ///   `F = layout.feature_dim()`.
    pub fn layers(&self) -> Vec<(usize, usize)> {
        let head = 2 * self.act_dim;
        match self.kind {
            ActorKind::Mlp => {
                let mut v = Vec::new();
                let mut prev = self.layout.obs_dim();
                for &h in &self.mlp_hidden {
                    v.push((prev, h));
                    prev = h;
                }
                v.push((prev, head));
                v
            }
            ActorKind::Concerto => {
                let h = self.concerto_hidden;
                vec![(self.layout.feature_dim(), 2 * h), (h, h), (h, head)]
            }
        }
    }

    /// Total number of actor parameters (length of the flat weight vector).
    pub fn num_params(&self) -> usize {
        self.layers().iter().map(|(i, o)| i * o + o).sum()
    }

    /// Fresh weights in flat order: torch's `nn.Linear` default, `U(−1/√in, 1/√in)` for
    /// weights and biases alike.
    pub fn init_weights(&self, rng: &mut impl Rng) -> Vec<f32> {
        let mut w = Vec::with_capacity(self.num_params());
        for (i, o) in self.layers() {
            let b = 1.0 / (i as f32).sqrt();
            let u = Uniform::new_inclusive(-b, b).expect("finite positive bound");
            w.extend((0..i * o + o).map(|_| u.sample(rng)));
        }
        w
    }
}

/// The Concerto feature map of one observation (§3.6: tensor subtraction), written into `out`
/// (length `layout.feature_dim()`), in this order, every block `wings` wide:
///
/// 1. tracking errors `e_i = ref_i − meas_0`, `i = 0..n` (what the error would become if the
///    wings stayed where they are),
/// 2. measured angular increments `Δφ_j = meas_j − meas_{j+1}`, `j = 0..m−1` (velocity /
///    differentiation between states, no RNN),
/// 3. reference increments `Δr_i = ref_{i+1} − ref_i`, `i = 0..n−1`,
/// 4. the current angle `meas_0` (the stiffness is position dependent),
/// 5. the last `m` applied torques `tq_j`.
///
/// The burn actor computes exactly the same blocks with `narrow` + `sub` on the batch.
/// Errors if `obs` is not `layout.obs_dim()` long or `out` not `layout.feature_dim()`.
pub fn concerto_features(layout: &ObsLayout, obs: &[f32], out: &mut [f32]) -> Result<(), SacError> {
    layout.validate()?;
    for (what, len, expected) in [
        ("obs", obs.len(), layout.obs_dim()),
        ("features", out.len(), layout.feature_dim()),
    ] {
        if len != expected {
            return Err(SacError::Length {
                what,
                expected,
                got: len,
            });
        }
    }
    features_unchecked(layout, obs, out);
    Ok(())
}

/// The feature map as a matrix `M [obs_dim, feature_dim]`, row-major, with `f = obs · M`: the
/// map is linear (differences and copies), so row `i` is the features of the unit vector `e_i`.
/// The burn actor multiplies by it: one matmul instead of a dozen narrow/sub/cat nodes in the
/// autodiff graph per forward.
pub(crate) fn feature_matrix(layout: &ObsLayout) -> Vec<f32> {
    let (d, f) = (layout.obs_dim(), layout.feature_dim());
    let mut m = vec![0.0; d * f];
    let mut e = vec![0.0; d];
    for (i, row) in m.chunks_exact_mut(f).enumerate() {
        e[i] = 1.0;
        features_unchecked(layout, &e, row);
        e[i] = 0.0;
    }
    m
}

/// [`concerto_features`] without the length checks (lengths validated by the caller).
pub(crate) fn features_unchecked(layout: &ObsLayout, obs: &[f32], out: &mut [f32]) {
    let (w, n, m) = (layout.wings, layout.n_ref, layout.m_hist);
    let refs = &obs[..n * w];
    let meas = &obs[n * w..(n + m) * w];
    let tq = &obs[(n + m) * w..(n + 2 * m) * w];
    let mut k = 0;
    for i in 0..n {
        for q in 0..w {
            out[k] = refs[i * w + q] - meas[q];
            k += 1;
        }
    }
    for j in 0..m - 1 {
        for q in 0..w {
            out[k] = meas[j * w + q] - meas[(j + 1) * w + q];
            k += 1;
        }
    }
    for i in 0..n - 1 {
        for q in 0..w {
            out[k] = refs[(i + 1) * w + q] - refs[i * w + q];
            k += 1;
        }
    }
    out[k..k + w].copy_from_slice(&meas[..w]);
    k += w;
    out[k..k + m * w].copy_from_slice(tq);
}
