//! Constants derived once per (parameters, condition): strip integrals, Reynolds number, lever arms,
//! motor spring. Everything the right-hand side needs that does not depend on the state.

use std::f64::consts::PI;

use crate::membrane::{kws_offset, kws_raw};
use crate::quadrature::integrate;
use crate::{Condition, PerWing, PlantError, PlantParams};

/// State-independent constants of the model for one condition.
#[derive(Debug, Clone, PartialEq)]
pub struct Derived {
    pub params: PlantParams,
    /// Wing area S = ∫c dr (eq 16).
    pub area: f64,
    /// Mean chord c̄.
    pub c_bar: f64,
    /// Aspect ratio R²/S (eq 17 as written).
    pub aspect_ratio: f64,
    /// Second-moment radius R₂ = √(∫c r² dr / S) (eq 18).
    pub r2: f64,
    pub i_cr3: f64,
    pub i_c2r2: f64,
    pub i_c2r: f64,
    pub i_c3: f64,
    pub i_c3r: f64,
    pub i_c4: f64,
    /// Reynolds number per wing from the reference kinematics (plant-spec §3).
    pub reynolds: PerWing,
    /// C_rot1 = 0.842 − 0.507 Re^−0.158 per wing (eq 40).
    pub c_rot1: PerWing,
    /// f_add = f_λ f_AR f_aa ρπ/4 per wing (eqs 53–56).
    pub f_add: PerWing,
    /// Rotational-force lever arms: chordwise 0.398 c̄ (eq 46) and spanwise 0.993 R₂ (eq 45).
    pub lc_rot: f64,
    pub ls_rot: f64,
    /// Added-mass lever arms: chordwise 0.5 c̄ and spanwise 1.078 R₂ (eqs 59/60, names swapped).
    pub lc_add: f64,
    pub ls_add: f64,
    /// k_ws(θ_tat), the normaliser of eq (75).
    pub kws_ref: f64,
    /// ((k1 − g(0))/k1)², the constant part of k_ws.
    pub kws_offset: f64,
    /// Motor spring K_motor = K_ref f² (eq 94).
    pub k_motor: f64,
    /// Amplitudes (rad) and ω = 2πf of the condition: the tandem model normalises by them.
    pub amplitudes: PerWing,
    pub omega: f64,
    /// Inverse-free mass matrix entries M11 = J_motor + J_zz, M12 = J_yz, M22 = J_yy (eqs 2–9).
    pub m11: f64,
    pub m12: f64,
    pub m22: f64,
}

impl Derived {
    pub fn new(params: &PlantParams, condition: &Condition) -> Result<Self, PlantError> {
        params.validate()?;
        condition.validate()?;
        let p = params;
        let root = p.r - p.b;
        let chord = |r: f64| p.c_r + (p.c_t - p.c_r) * (r - root) / p.b;
        let int = |g: &dyn Fn(f64, f64) -> f64| integrate(root, p.b, |r| g(r, chord(r)));
        let area = int(&|_, c| c);
        let c_bar = 0.5 * (p.c_r + p.c_t);
        let aspect_ratio = p.r * p.r / area;
        let r2 = (int(&|r, c| c * r * r) / area).sqrt();
        let amplitudes = condition.amplitudes_rad();
        let f = condition.frequency_hz;
        let reynolds = amplitudes.map(|a| (4.0 * a.abs() * f * r2 * c_bar / p.nu).max(10.0));
        let c_rot1 = reynolds.map(|re| 0.842 - 0.507 * re.powf(-0.158));
        let lambda = p.c_t / p.c_r;
        let f_lambda = 47.7 * lambda.powf(-0.0019) - 46.7; // eq (54)
        let f_ar = 1.294 - 0.590 * aspect_ratio.powf(-0.662); // eq (55)
        // eq (56): the printed exponent "-06876" is read as -0.6876.
        let f_add = reynolds
            .map(|re| f_lambda * f_ar * (0.776 + 1.911 * re.powf(-0.6876)) * p.rho * PI / 4.0);
        let m11 = p.m11();
        let k_ref = p.k_ref_fac * m11 * (2.0 * PI).powi(2);
        Ok(Derived {
            params: p.clone(),
            area,
            c_bar,
            aspect_ratio,
            r2,
            i_cr3: int(&|r, c| c * r.powi(3)),
            i_c2r2: int(&|r, c| c * c * r * r),
            i_c2r: int(&|r, c| c * c * r),
            i_c3: int(&|_, c| c.powi(3)),
            i_c3r: int(&|r, c| c.powi(3) * r),
            i_c4: int(&|_, c| c.powi(4)),
            reynolds,
            c_rot1,
            f_add,
            lc_rot: 0.398 * c_bar,
            ls_rot: 0.993 * r2,
            lc_add: 0.500 * c_bar,
            ls_add: 1.078 * r2,
            kws_ref: kws_raw(p, p.theta_tat, kws_offset(p)),
            kws_offset: kws_offset(p),
            k_motor: k_ref * f * f,
            amplitudes,
            omega: condition.omega(),
            m11,
            m12: p.j_yz,
            m22: p.j_yy,
        })
    }
}
