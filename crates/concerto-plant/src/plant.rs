//! The `Plant` trait a bench driver implements, and the simulated bench behind it.

use crate::dynamics::Dynamics;
use crate::{Condition, DT, PerWing, PlantError, PlantParams, STATE_DIM, State};

/// What a controller can see of the bench: flapping angles and rates.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    pub phi: PerWing,
    pub phi_dot: PerWing,
}

/// The bench as the controllers see it: observe, apply four torques, advance one 0.5 ms step.
/// A real bench driver implements this in place of [`TandemWingPlant`].
pub trait Plant {
    /// The latest measurement (after the last `advance`).
    fn measure(&self) -> Measurement;
    /// The bench's true angles and rates, without sensor noise. Only a simulated bench knows them;
    /// a real bench driver (and the ideal simulator) has nothing better than its measurement, the
    /// default. Scoring uses it beside the measured error (docs/robustness.md); no controller sees it.
    fn truth(&self) -> Measurement {
        self.measure()
    }
    /// Set the motor torques (N·m) that act during the next step.
    fn apply_torque(&mut self, torque: PerWing);
    /// Advance one environment step of [`DT`]. A non-finite state is an error and ends the episode.
    fn advance(&mut self) -> Result<(), PlantError>;
    /// Number of completed steps since the start (time is `steps() * DT`).
    fn steps(&self) -> u64;
    /// Bring the bench back to rest at step 0 (a new episode).
    fn reset(&mut self);
}

/// The simulated bench: RK4 with `nsub` substeps per step, torque held over the step (plant-spec §6).
#[derive(Debug, Clone)]
pub struct TandemWingPlant {
    dynamics: Dynamics,
    state: State,
    torque: PerWing,
    steps: u64,
    h: f64,
    nsub: u32,
}

impl TandemWingPlant {
    /// A bench at rest (all zeros, plant-spec §6).
    pub fn new(params: &PlantParams, condition: &Condition) -> Result<Self, PlantError> {
        let dynamics = Dynamics::new(params, condition)?;
        let nsub = params.nsub;
        Ok(TandemWingPlant {
            dynamics,
            state: [0.0; STATE_DIM],
            torque: [0.0; 4],
            steps: 0,
            h: DT / nsub as f64,
            nsub,
        })
    }

    /// The full 16-state (including the passive pitch angles a real bench may not measure).
    pub fn state(&self) -> &State {
        &self.state
    }

    pub fn dynamics(&self) -> &Dynamics {
        &self.dynamics
    }

    /// One classical RK4 substep of length h.
    fn rk4(&self, x: &State, u: &PerWing, h: f64) -> State {
        let f = |y: &State| self.dynamics.derivative(y, u);
        let axpy = |a: f64, k: &State| -> State { std::array::from_fn(|i| x[i] + a * k[i]) };
        let k1 = f(x);
        let k2 = f(&axpy(0.5 * h, &k1));
        let k3 = f(&axpy(0.5 * h, &k2));
        let k4 = f(&axpy(h, &k3));
        std::array::from_fn(|i| x[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
    }
}

impl Plant for TandemWingPlant {
    fn measure(&self) -> Measurement {
        let s = &self.state;
        Measurement {
            phi: [s[0], s[1], s[2], s[3]],
            phi_dot: [s[4], s[5], s[6], s[7]],
        }
    }

    fn apply_torque(&mut self, torque: PerWing) {
        self.torque = torque;
    }

    fn advance(&mut self) -> Result<(), PlantError> {
        let mut x = self.state;
        for _ in 0..self.nsub {
            x = self.rk4(&x, &self.torque, self.h);
        }
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(PlantError::NonFinite {
                step: self.steps + 1,
                wing: i % 4 + 1,
            });
        }
        self.state = x;
        self.steps += 1;
        Ok(())
    }

    fn steps(&self) -> u64 {
        self.steps
    }

    fn reset(&mut self) {
        self.state = [0.0; STATE_DIM];
        self.torque = [0.0; 4];
        self.steps = 0;
    }
}
