//! Observation layout of ConcertoRL §3.4 (eqs. 95–97).
//!
//! The state (eq. 95) is `s_t = [E_{0+n} … E_0, (S_{t-1}, A_{t-1}) … (S_{t-m}, A_{t-m})]`: the
//! next `n` expected flapping angles of every wing (eq. 96), the last `m` measured angles
//! (eq. 97) and the last `m` applied torques. This crate fixes the flat order of those values:
//!
//! ```text
//! obs = [ ref_0[w0..w3], ref_1[..], …, ref_{n-1}[..],      // ref_0 = next reference (nearest future)
//!         meas_0[w0..w3], meas_1[..], …, meas_{m-1}[..],   // meas_0 = most recent measurement
//!         tq_0[w0..w3],   tq_1[..],   …, tq_{m-1}[..] ]    // tq_0 = most recent applied torque
//! ```
//!
//! All values are normalised by the caller (angles ÷ amplitude, torques ÷ torque scale).
//!
//! **Angle filter** (beyond the paper; docs/robustness.md): with `angle_filter_slots = Some(N)` the
//! `meas_j` blocks hold φ_ref − Ê instead of the raw measured φ of eq 97, where Ê is an exponential
//! average of the measured tracking error, Ê_k = Ê_{k−1} + (E_k − Ê_{k−1})/N. The reference is
//! known exactly, so only the small error is smoothed (and lags), never the large flapping motion.

use serde::{Deserialize, Serialize};

use crate::PolicyError;

/// Shape and encoding of the flat observation vector (see the module doc for the order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObsLayout {
    /// `n`: number of future reference angles per wing.
    pub n_ref: usize,
    /// `m`: number of past measured angles and past torques per wing.
    pub m_hist: usize,
    /// Number of wings / motors (4 on the bench).
    pub wings: usize,
    /// `N` of the angle filter (module doc): the measured angles enter the history through an
    /// exponential average of the tracking error with weight 1/N. `None`: raw angles (eq 97).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle_filter_slots: Option<u32>,
}

impl ObsLayout {
    /// Layout for the 4-wing bench.
    pub fn new(n_ref: usize, m_hist: usize) -> Self {
        Self {
            n_ref,
            m_hist,
            wings: 4,
            angle_filter_slots: None,
        }
    }

    /// The same shape with the angle filter of `n` slots (`None`: raw angles).
    pub fn with_angle_filter(self, n: Option<u32>) -> Self {
        Self {
            angle_filter_slots: n,
            ..self
        }
    }

    /// Length of the flat observation: `wings · (n + 2m)`.
    pub fn obs_dim(&self) -> usize {
        self.wings * (self.n_ref + 2 * self.m_hist)
    }

    /// Offset of the first measured angle block (`meas_0`).
    pub fn meas_offset(&self) -> usize {
        self.wings * self.n_ref
    }

    /// Offset of the first torque block (`tq_0`).
    pub fn torque_offset(&self) -> usize {
        self.wings * (self.n_ref + self.m_hist)
    }

    /// Length of the Concerto actor's feature vector (see [`crate::concerto_features`] /
    /// docs/actor.md):
    /// `wings · (n + (m−1) + (n−1) + 1 + m) = wings · (2n + 2m − 1)`.
    pub fn feature_dim(&self) -> usize {
        self.wings * (2 * self.n_ref + 2 * self.m_hist - 1)
    }

    /// Rejects empty layouts.
    pub fn validate(&self) -> Result<(), PolicyError> {
        if self.n_ref == 0 || self.m_hist == 0 || self.wings == 0 {
            return Err(PolicyError::Config(format!(
                "ObsLayout needs n_ref, m_hist, wings >= 1, got {self:?}"
            )));
        }
        if self.angle_filter_slots == Some(0) {
            return Err(PolicyError::Config(
                "angle_filter_slots must be >= 1 (1 = no smoothing), or absent".into(),
            ));
        }
        Ok(())
    }
}
