//! The right-hand side of the bench: Lagrangian dynamics (eqs 2–14) with the aerodynamic, membrane,
//! tandem and motor-spring loads. Pure function of (state, torque).

use std::f64::consts::PI;

use crate::aero::{AddedMass, AeroTorques, single_wing_aero};
use crate::membrane::{MembraneTerms, membrane};
use crate::tandem::tandem_coefficients;
use crate::{Condition, Derived, PerWing, PlantError, PlantParams, STATE_DIM, State};

/// Wings 2 and 3 (indices 1, 2) carry the extra −π·K_motor term of eqs (3)–(9), kept as a preload
/// bias torque (plant-spec §2).
const PRELOAD_MASK: PerWing = [0.0, 1.0, 1.0, 0.0];

/// Every load on one wing at one state, for conformance checks and diagnostics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WingLoads {
    pub single: AeroTorques,
    pub added_mass: AddedMass,
    /// Clipped C_T in percent (eq 102).
    pub c_t_percent: f64,
    /// Tandem factor g = 1 + tandem_scale·C_T (eqs 11–14).
    pub tandem_factor: f64,
    pub membrane: MembraneTerms,
}

/// The model of one bench under one condition.
#[derive(Debug, Clone, PartialEq)]
pub struct Dynamics {
    pub derived: Derived,
}

impl Dynamics {
    pub fn new(params: &PlantParams, condition: &Condition) -> Result<Self, PlantError> {
        Ok(Dynamics {
            derived: Derived::new(params, condition)?,
        })
    }

    /// Loads on every wing at state `x`.
    pub fn loads(&self, x: &State) -> [WingLoads; 4] {
        let d = &self.derived;
        let p = &d.params;
        let phi: PerWing = [x[0], x[1], x[2], x[3]];
        let phi_dot: PerWing = [x[4], x[5], x[6], x[7]];
        let c_t = if p.tandem_on {
            tandem_coefficients(d, &phi, &phi_dot)
        } else {
            [0.0; 4]
        };
        std::array::from_fn(|i| {
            let (single, added_mass) = single_wing_aero(d, i, phi_dot[i], x[8 + i], x[12 + i]);
            let (c_t_percent, tandem_factor) = if p.tandem_on {
                let c = match p.tandem_clip {
                    Some(lim) => c_t[i].clamp(-lim, lim),
                    None => c_t[i],
                };
                (c, 1.0 + p.tandem_scale * c)
            } else {
                (0.0, 1.0)
            };
            WingLoads {
                single,
                added_mass,
                c_t_percent,
                tandem_factor,
                membrane: membrane(d, x[8 + i], x[12 + i], phi_dot[i]),
            }
        })
    }

    /// ẋ = f(x, u) with motor torques `u` (N·m). Per wing, (M + g·M_add)·[φ̈, θ̈] = [Q_φ, Q_θ] with
    /// Q_φ = T_motor − K_motor(φ + π·[wing 2, 3]) + g·T_z and Q_θ = g·T_y − C_wing θ̇ − 2 K_wing θ
    /// (eqs 2–10, plant-spec §2; eq 10 duplicates 9 and is ignored).
    pub fn derivative(&self, x: &State, u: &PerWing) -> State {
        let d = &self.derived;
        let k = d.k_motor;
        let loads = self.loads(x);
        let mut dx = [0.0; STATE_DIM];
        for i in 0..4 {
            let l = &loads[i];
            let g = l.tandem_factor;
            let (t_y, t_z) = (l.single.t_y * g, l.single.t_z * g);
            let (phi, theta, theta_dot) = (x[i], x[8 + i], x[12 + i]);
            let mut q_phi = u[i] - k * phi + t_z;
            if d.params.preload {
                q_phi -= k * PI * PRELOAD_MASK[i];
            }
            let q_theta = t_y - l.membrane.c_wing * theta_dot - 2.0 * l.membrane.k_wing * theta;
            let a = &l.added_mass;
            let m11 = d.m11 + g * a.a11;
            let m12 = d.m12 + g * a.a12;
            let m21 = d.m12 + g * a.a21;
            let m22 = d.m22 + g * a.a22;
            let det = m11 * m22 - m12 * m21;
            dx[i] = x[4 + i];
            dx[4 + i] = (m22 * q_phi - m12 * q_theta) / det;
            dx[8 + i] = theta_dot;
            dx[12 + i] = (-m21 * q_phi + m11 * q_theta) / det;
        }
        dx
    }

    /// The bias torque that cancels the preload of wings 2 and 3 (used by open-loop tests).
    pub fn preload_torque(&self) -> PerWing {
        if self.derived.params.preload {
            PRELOAD_MASK.map(|m| m * PI * self.derived.k_motor)
        } else {
            [0.0; 4]
        }
    }
}
