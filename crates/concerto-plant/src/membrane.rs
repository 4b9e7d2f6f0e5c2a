//! Membrane tension (eqs 72–79), taken as printed (plant-spec §4): the squared argument of the
//! sigmoid in (73) is kept.

use crate::{Derived, PlantParams};

/// Membrane stiffness and damping of one wing at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MembraneTerms {
    /// K_wing (eq 74), N·m/rad.
    pub k_wing: f64,
    /// C_wing (eq 79), N·m·s/rad.
    pub c_wing: f64,
}

/// The membrane shape function g(x) = exp(−½((x−μ)/σ)⁸)/(σ√(2π)) used by eqs (75)–(78).
fn shape(p: &PlantParams, x: f64) -> f64 {
    let z = (x - p.mu) / p.sigma;
    let z2 = z * z;
    let z4 = z2 * z2;
    (-0.5 * (z4 * z4)).exp() / (p.sigma * (2.0 * std::f64::consts::PI).sqrt())
}

/// The constant second term ((k1 − g(0))/k1)² of k_ws (computed once per plant).
pub(crate) fn kws_offset(p: &PlantParams) -> f64 {
    let b = (p.k1 - shape(p, 0.0)) / p.k1;
    b * b
}

/// k_ws(θ) = ((k1 − g(k1θ))/k1)² − ((k1 − g(0))/k1)² (eqs 75–78): ≈0 when slack, rising when taut.
/// `offset` is [`kws_offset`].
pub(crate) fn kws_raw(p: &PlantParams, theta: f64, offset: f64) -> f64 {
    let a = (p.k1 - shape(p, p.k1 * theta)) / p.k1;
    a * a - offset
}

/// Eqs (72)–(79) for one wing: C_tens = C_scale1·θ̇φ̇ − C_move; C_Tension = C_c1/(1 + e^(−C_tens²));
/// K_wing = C_Tension·k_ws(θ)/k_ws(θ_tat); C_wing = C_Tension·C_wing_ref.
pub fn membrane(d: &Derived, theta: f64, theta_dot: f64, phi_dot: f64) -> MembraneTerms {
    let p = &d.params;
    let c_tens = p.c_scale1 * (theta_dot * phi_dot) - p.c_move; // (72)
    let c_tension = p.c_c1 / (1.0 + (-(c_tens * c_tens)).exp()); // (73), literal square
    let kws = kws_raw(p, theta, d.kws_offset) / d.kws_ref; // (75)-(78)
    MembraneTerms {
        k_wing: c_tension * kws,
        c_wing: c_tension * p.c_wing_ref,
    } // (74), (79)
}
