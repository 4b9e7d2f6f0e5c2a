//! The CPG reference of eq (1): φ_ref,i(t) = A_i sin(2πft + ϕ_i).

use crate::{Condition, PerWing};

/// Reference flapping angles for one condition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    amplitudes: PerWing,
    phases: PerWing,
    omega: f64,
}

impl Reference {
    pub fn new(c: &Condition) -> Self {
        Reference {
            amplitudes: c.amplitudes_rad(),
            phases: c.phases_rad,
            omega: c.omega(),
        }
    }

    /// φ_ref at time `t` seconds, rad (eq 1).
    pub fn angles(&self, t: f64) -> PerWing {
        std::array::from_fn(|i| self.amplitudes[i] * (self.omega * t + self.phases[i]).sin())
    }

    /// dφ_ref/dt at time `t`, rad/s (the derivative of eq 1).
    pub fn rates(&self, t: f64) -> PerWing {
        std::array::from_fn(|i| {
            self.amplitudes[i] * self.omega * (self.omega * t + self.phases[i]).cos()
        })
    }

    /// Amplitudes in rad (used to normalise observations).
    pub fn amplitudes(&self) -> PerWing {
        self.amplitudes
    }
}
