//! Uniform replay ring over flat `f32` storage: one `Vec<f32>` per field, allocated once at
//! full capacity, no per-transition allocation. A full buffer overwrites the oldest transition.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::SacError;
use crate::error::check_slice;

/// Ring buffer of `(obs, action, reward, next_obs, done)`.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    obs_dim: usize,
    act_dim: usize,
    capacity: usize,
    len: usize,
    next: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    next_obs: Vec<f32>,
    done: Vec<f32>,
}

/// A sampled minibatch, row-major `[batch, dim]` per field.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Observations `[B, obs_dim]`.
    pub obs: Vec<f32>,
    /// Actions `[B, act_dim]`.
    pub act: Vec<f32>,
    /// Stored (scaled, penalised) rewards `[B]`.
    pub rew: Vec<f32>,
    /// Next observations `[B, obs_dim]`.
    pub next_obs: Vec<f32>,
    /// 1.0 for terminal transitions, else 0.0, `[B]`.
    pub done: Vec<f32>,
}

/// Plain-vector export of a buffer's contents, oldest transition first (what a learner
/// checkpoints). `serde` derives make it storable in any format the caller likes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ReplayExport {
    /// Observation length.
    pub obs_dim: usize,
    /// Action length.
    pub act_dim: usize,
    /// Observations, `len · obs_dim`.
    pub obs: Vec<f32>,
    /// Actions, `len · act_dim`.
    pub act: Vec<f32>,
    /// Rewards, `len`.
    pub rew: Vec<f32>,
    /// Next observations, `len · obs_dim`.
    pub next_obs: Vec<f32>,
    /// Done flags (0/1), `len`.
    pub done: Vec<f32>,
}

impl ReplayBuffer {
    /// An empty ring holding at most `capacity` transitions (memory: `capacity · (2·obs_dim +
    /// act_dim + 2) · 4` bytes, reserved up front).
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize) -> Result<Self, SacError> {
        if capacity == 0 || obs_dim == 0 || act_dim == 0 {
            return Err(SacError::Config(
                "replay capacity, obs_dim and act_dim must be >= 1".into(),
            ));
        }
        Ok(Self {
            obs_dim,
            act_dim,
            capacity,
            len: 0,
            next: 0,
            obs: vec![0.0; capacity * obs_dim],
            act: vec![0.0; capacity * act_dim],
            rew: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            done: vec![0.0; capacity],
        })
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Maximum number of transitions.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Stores one transition (validated first: nothing is written on error).
    pub fn push(
        &mut self,
        obs: &[f32],
        act: &[f32],
        reward: f32,
        next_obs: &[f32],
        done: bool,
    ) -> Result<(), SacError> {
        check_slice("obs", obs, self.obs_dim)?;
        check_slice("action", act, self.act_dim)?;
        check_slice("reward", &[reward], 1)?;
        check_slice("next_obs", next_obs, self.obs_dim)?;
        let (i, od, ad) = (self.next, self.obs_dim, self.act_dim);
        self.obs[i * od..(i + 1) * od].copy_from_slice(obs);
        self.act[i * ad..(i + 1) * ad].copy_from_slice(act);
        self.rew[i] = reward;
        self.next_obs[i * od..(i + 1) * od].copy_from_slice(next_obs);
        self.done[i] = if done { 1.0 } else { 0.0 };
        self.next = (i + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        Ok(())
    }

    /// `batch` transitions drawn uniformly with replacement, written into `out` (its vectors
    /// are reused). Requires a non-empty buffer.
    pub fn sample_into(&self, batch: usize, rng: &mut impl Rng, out: &mut Batch) {
        let (od, ad) = (self.obs_dim, self.act_dim);
        out.obs.clear();
        out.act.clear();
        out.rew.clear();
        out.next_obs.clear();
        out.done.clear();
        for _ in 0..batch {
            let i = rng.random_range(0..self.len);
            out.obs.extend_from_slice(&self.obs[i * od..(i + 1) * od]);
            out.act.extend_from_slice(&self.act[i * ad..(i + 1) * ad]);
            out.rew.push(self.rew[i]);
            out.next_obs
                .extend_from_slice(&self.next_obs[i * od..(i + 1) * od]);
            out.done.push(self.done[i]);
        }
    }

    /// Storage slot of the `k`-th oldest transition.
    fn slot(&self, k: usize) -> usize {
        if self.len < self.capacity {
            k
        } else {
            (self.next + k) % self.capacity
        }
    }

    /// Copies the contents out, oldest first.
    pub fn export(&self) -> ReplayExport {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let mut e = ReplayExport {
            obs_dim: od,
            act_dim: ad,
            ..Default::default()
        };
        for k in 0..self.len {
            let i = self.slot(k);
            e.obs.extend_from_slice(&self.obs[i * od..(i + 1) * od]);
            e.act.extend_from_slice(&self.act[i * ad..(i + 1) * ad]);
            e.rew.push(self.rew[i]);
            e.next_obs
                .extend_from_slice(&self.next_obs[i * od..(i + 1) * od]);
            e.done.push(self.done[i]);
        }
        e
    }

    /// Replaces the contents by `e` (validated whole first). If `e` holds more transitions than
    /// the capacity, only the newest `capacity` are kept.
    pub fn import(&mut self, e: &ReplayExport) -> Result<(), SacError> {
        let n = e.rew.len();
        let bad = |m: String| Err(SacError::Checkpoint(m));
        if e.obs_dim != self.obs_dim || e.act_dim != self.act_dim {
            return bad(format!(
                "replay dims {}/{} do not match buffer {}/{}",
                e.obs_dim, e.act_dim, self.obs_dim, self.act_dim
            ));
        }
        if e.obs.len() != n * self.obs_dim
            || e.next_obs.len() != n * self.obs_dim
            || e.act.len() != n * self.act_dim
            || e.done.len() != n
        {
            return bad("replay export fields have inconsistent lengths".into());
        }
        let all = [&e.obs, &e.act, &e.rew, &e.next_obs, &e.done];
        if all.iter().any(|v| v.iter().any(|x| !x.is_finite())) {
            return bad("replay export holds non-finite values".into());
        }
        self.len = 0;
        self.next = 0;
        let (od, ad) = (self.obs_dim, self.act_dim);
        for k in n.saturating_sub(self.capacity)..n {
            self.push(
                &e.obs[k * od..(k + 1) * od],
                &e.act[k * ad..(k + 1) * ad],
                e.rew[k],
                &e.next_obs[k * od..(k + 1) * od],
                e.done[k] != 0.0,
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn ring_wraps_and_exports_oldest_first() {
        let mut rb = ReplayBuffer::new(3, 2, 1).unwrap();
        for t in 0..5 {
            let x = t as f32;
            rb.push(&[x, x], &[x], x, &[x + 1.0, x + 1.0], t == 4)
                .unwrap();
        }
        assert_eq!(rb.len(), 3);
        let e = rb.export();
        assert_eq!(e.rew, vec![2.0, 3.0, 4.0]);
        assert_eq!(e.obs, vec![2.0, 2.0, 3.0, 3.0, 4.0, 4.0]);
        assert_eq!(e.done, vec![0.0, 0.0, 1.0]);
        let mut rb2 = ReplayBuffer::new(3, 2, 1).unwrap();
        rb2.import(&e).unwrap();
        assert_eq!(rb2.export(), e);
        let mut small = ReplayBuffer::new(2, 2, 1).unwrap();
        small.import(&e).unwrap();
        assert_eq!(small.export().rew, vec![3.0, 4.0]);
    }

    #[test]
    fn push_validates_and_stores_nothing_on_error() {
        let mut rb = ReplayBuffer::new(4, 2, 1).unwrap();
        assert!(matches!(
            rb.push(&[0.0], &[0.0], 0.0, &[0.0, 0.0], false),
            Err(SacError::Length { what: "obs", .. })
        ));
        assert!(matches!(
            rb.push(&[0.0, f32::NAN], &[0.0], 0.0, &[0.0, 0.0], false),
            Err(SacError::NonFinite {
                what: "obs",
                index: 1
            })
        ));
        assert!(
            rb.push(&[0.0, 0.0], &[0.0], f32::INFINITY, &[0.0, 0.0], false)
                .is_err()
        );
        assert_eq!(rb.len(), 0);
    }

    #[test]
    fn sampling_is_seeded_and_in_range() {
        let mut rb = ReplayBuffer::new(10, 1, 1).unwrap();
        for t in 0..7 {
            rb.push(&[t as f32], &[0.0], t as f32, &[0.0], false)
                .unwrap();
        }
        let mut a = Batch::default();
        let mut b = Batch::default();
        rb.sample_into(64, &mut StdRng::seed_from_u64(5), &mut a);
        rb.sample_into(64, &mut StdRng::seed_from_u64(5), &mut b);
        assert_eq!(a, b);
        assert!(a.rew.iter().all(|&r| (0.0..7.0).contains(&r)));
        assert_eq!(a.obs, a.rew);
    }
}
