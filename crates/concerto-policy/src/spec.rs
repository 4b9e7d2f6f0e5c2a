//! Architecture description shared by the burn actor (training path, concerto-sac's `actor.rs`)
//! and the plain-f32 [`Policy`](crate::Policy) (deployed inference path): layer shapes, the flat
//! weight order, weight initialisation and the Concerto feature map (ConcertoRL §3.6).
//!
//! **Flat weight order** (what `Sac::actor_weights` returns, `policy export` writes and
//! `Policy::from_weights` takes — an API boundary):
//! the layers of [`ActorSpec::layers`] in order; for each layer its weight matrix
//! `[in, out]` row-major (`W[i·out + j]` maps input `i` to output `j`), then its bias `[out]`.
//! The last layer (the head) has `2·act_dim` outputs: columns `0..act_dim` are the Gaussian
//! mean, columns `act_dim..2·act_dim` the raw log-σ (squashed into `[log_std_min, log_std_max]`).

use rand::Rng;
use rand::distr::{Distribution, Uniform};
use serde::{Deserialize, Serialize};

use crate::PolicyError;
use crate::layout::ObsLayout;

/// Which actor network to build.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActorKind {
    /// The §3.6 / Fig. 7 style network: differences + gated (multiplicative) features.
    Concerto,
    /// Plain ReLU MLP on the raw observation.
    Mlp,
}

impl std::str::FromStr for ActorKind {
    type Err = String;

    /// `concerto` or `mlp`, as on the command line and in an experiment spec.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "concerto" => Ok(Self::Concerto),
            "mlp" => Ok(Self::Mlp),
            other => Err(format!("actor must be concerto or mlp, got `{other}`")),
        }
    }
}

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
    pub fn validate(&self) -> Result<(), PolicyError> {
        self.layout.validate()?;
        if self.act_dim == 0 {
            return Err(PolicyError::Config("act_dim must be >= 1".into()));
        }
        if self.kind == ActorKind::Mlp
            && (self.mlp_hidden.is_empty() || self.mlp_hidden.contains(&0))
        {
            return Err(PolicyError::Config(
                "mlp_hidden must be non-empty, widths >= 1".into(),
            ));
        }
        if self.kind == ActorKind::Concerto && self.concerto_hidden == 0 {
            return Err(PolicyError::Config("concerto_hidden must be >= 1".into()));
        }
        if self.log_std_min.partial_cmp(&self.log_std_max) != Some(std::cmp::Ordering::Less) {
            return Err(PolicyError::Config(
                "log_std_min must be < log_std_max".into(),
            ));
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

/// The shape a user compares when two actors must be one network (a warm start): kind, widths,
/// observation layout, actions and the log-σ bounds.
impl std::fmt::Display for ActorSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let l = &self.layout;
        match self.kind {
            ActorKind::Concerto => write!(f, "concerto actor H={}", self.concerto_hidden)?,
            ActorKind::Mlp => write!(f, "mlp actor hidden {:?}", self.mlp_hidden)?,
        }
        write!(
            f,
            ", obs {} (n_ref {}, m_hist {}, {} wings, ",
            l.obs_dim(),
            l.n_ref,
            l.m_hist,
            l.wings
        )?;
        match l.angle_filter_slots {
            Some(n) => write!(f, "angle filter {n} slots)")?,
            None => write!(f, "raw angles)")?,
        }
        write!(
            f,
            ", {} actions, log σ in [{}, {}]",
            self.act_dim, self.log_std_min, self.log_std_max
        )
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
/// The burn actor computes exactly the same blocks (as one matmul by [`feature_matrix`]).
/// Errors if `obs` is not `layout.obs_dim()` long or `out` not `layout.feature_dim()`.
pub fn concerto_features(
    layout: &ObsLayout,
    obs: &[f32],
    out: &mut [f32],
) -> Result<(), PolicyError> {
    layout.validate()?;
    for (what, len, expected) in [
        ("obs", obs.len(), layout.obs_dim()),
        ("features", out.len(), layout.feature_dim()),
    ] {
        if len != expected {
            return Err(PolicyError::Length {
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
pub fn feature_matrix(layout: &ObsLayout) -> Vec<f32> {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn concerto_features_are_differences() {
        let layout = ObsLayout {
            n_ref: 2,
            m_hist: 2,
            wings: 1,
            angle_filter_slots: None,
        };
        // ref0, ref1, meas0, meas1, tq0, tq1
        let obs = [1.0, 3.0, 0.5, 0.25, 0.1, 0.2];
        let mut f = vec![0.0; layout.feature_dim()];
        concerto_features(&layout, &obs, &mut f).unwrap();
        assert!(concerto_features(&layout, &obs[..5], &mut f).is_err());
        // e0, e1, dphi0, dr0, meas0, tq0, tq1
        assert_eq!(f, vec![0.5, 2.5, 0.25, 2.0, 0.5, 0.1, 0.2]);
    }

    #[test]
    fn feature_matrix_is_the_feature_map() {
        let layout = ObsLayout::new(2, 3);
        let (d, f) = (layout.obs_dim(), layout.feature_dim());
        let m = feature_matrix(&layout);
        let obs: Vec<f32> = (0..d).map(|i| (i as f32 * 0.37).sin()).collect();
        let mut want = vec![0.0; f];
        concerto_features(&layout, &obs, &mut want).unwrap();
        for j in 0..f {
            let got: f32 = (0..d).map(|i| obs[i] * m[i * f + j]).sum();
            assert!(
                (got - want[j]).abs() < 1e-6,
                "feature {j}: {got} vs {}",
                want[j]
            );
        }
    }

    #[test]
    fn actor_kind_parses_and_specs_validate() {
        assert_eq!("concerto".parse::<ActorKind>(), Ok(ActorKind::Concerto));
        assert_eq!("mlp".parse::<ActorKind>(), Ok(ActorKind::Mlp));
        assert!("lstm".parse::<ActorKind>().is_err());
        let spec = ActorSpec {
            layout: ObsLayout::new(2, 2),
            act_dim: 4,
            kind: ActorKind::Mlp,
            mlp_hidden: vec![8],
            concerto_hidden: 4,
            log_std_min: -5.0,
            log_std_max: 2.0,
        };
        spec.validate().unwrap();
        // obs 24 → 8 → 8 (head), weights then biases per layer.
        assert_eq!(spec.layers(), vec![(24, 8), (8, 8)]);
        assert_eq!(spec.num_params(), 24 * 8 + 8 + 8 * 8 + 8);
        for bad in [
            ActorSpec {
                act_dim: 0,
                ..spec.clone()
            },
            ActorSpec {
                mlp_hidden: vec![0],
                ..spec.clone()
            },
            ActorSpec {
                log_std_min: 3.0,
                ..spec.clone()
            },
            ActorSpec {
                layout: ObsLayout::new(0, 2),
                ..spec.clone()
            },
        ] {
            assert!(
                matches!(bad.validate(), Err(PolicyError::Config(_))),
                "{bad:?}"
            );
        }
    }
}
