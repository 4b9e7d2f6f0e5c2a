//! Quasi-steady aerodynamics of one wing (eqs 15–71), as closed-form strip integrals (plant-spec §3).
//!
//! Velocities come from flapping only: U = |φ̇| r and sin α = |cos θ| (α = 90° − |θ|).

use crate::Derived;

/// Aerodynamic torques of a single wing without added mass (eqs 70/71): about the pitch axis (T_y)
/// and the flapping axis (T_z), N·m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AeroTorques {
    pub t_y: f64,
    pub t_z: f64,
}

/// The added-mass matrix of eq (53) moved to the left-hand side: the generalised forces are
/// −[[a11, a12], [a21, a22]]·[φ̈, θ̈].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AddedMass {
    pub a11: f64,
    pub a12: f64,
    pub a21: f64,
    pub a22: f64,
}

/// Eqs (15)–(71) for wing `wing` at (φ̇, θ, θ̇): translational, rotational-circulation and
/// rotational-damping torques, and the added-mass matrix.
pub fn single_wing_aero(
    d: &Derived,
    wing: usize,
    phi_dot: f64,
    theta: f64,
    theta_dot: f64,
) -> (AeroTorques, AddedMass) {
    let rho = d.params.rho;
    let (sth, cth) = theta.sin_cos();
    // Translational force (21), (24), (26)–(28): C_N = 3.48 sin α, opposing the normal velocity.
    let kt = 0.5 * rho * 3.48 * phi_dot * phi_dot.abs() * cth;
    let mut t_z = -kt * d.i_cr3;
    let mut t_y = -kt * 0.388 * d.i_c2r2;
    // Rotational circulation (35) with c² (dimension fix), f_r = 1; f_α from α = 90° − |θ|.
    let cos_alpha = sth.abs();
    let f_alpha = if cos_alpha > std::f64::consts::FRAC_1_SQRT_2 {
        1.0
    } else {
        std::f64::consts::SQRT_2 * cos_alpha
    };
    let f_rot = f_alpha * d.c_rot1[wing] * rho * phi_dot.abs() * theta_dot * d.i_c2r;
    t_y -= f_rot * d.lc_rot; // lever arm (46)
    t_z -= f_rot * d.ls_rot; // lever arm (45)
    // Rotational damping, second term of (36): dF = −2.67 ρ (θ̇z)|θ̇z| dz dr over z ∈ [−c, 0].
    let q = 2.67 * rho * theta_dot * theta_dot.abs();
    t_y -= q * d.i_c4 / 4.0;
    t_z -= q * d.i_c3r / 3.0;
    // Added mass (53) with cos θ = sin α in place of the printed sin|θ|.
    let added = if d.params.added_mass {
        let m_phi = d.f_add[wing] * cth * d.i_c2r;
        let m_theta = d.f_add[wing] * d.i_c3 / 2.0;
        AddedMass {
            a11: d.ls_add * m_phi,
            a12: d.ls_add * m_theta,
            a21: d.lc_add * m_phi,
            a22: d.lc_add * m_theta,
        }
    } else {
        AddedMass {
            a11: 0.0,
            a12: 0.0,
            a21: 0.0,
            a22: 0.0,
        }
    };
    (AeroTorques { t_y, t_z }, added)
}
