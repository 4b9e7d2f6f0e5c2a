//! Every constant of the bench in one struct. Defaults are `shared/plant-spec.md` §7 (and the numpy
//! reference's `DEFAULTS`); Appendix A gives the inertias.

use serde::{Deserialize, Serialize};

use crate::PlantError;
use crate::bench::BenchRealism;

/// Physical and numerical parameters of the tandem-wing bench.
///
/// Field names are the TOML keys; the spec's spellings (`R`, `c_R`, `C_c1`, ...) are accepted as aliases.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantParams {
    /// Motor rotor inertia J_motor, kg·m² (Appendix A).
    pub j_motor: f64,
    /// Wing inertia about the flapping axis J_zz, kg·m² (Appendix A).
    pub j_zz: f64,
    /// Wing inertia about the pitch axis J_yy, kg·m² (Appendix A).
    pub j_yy: f64,
    /// Product of inertia J_yz, kg·m² (Appendix A).
    pub j_yz: f64,
    /// Wing tip radius R, m (plant-spec §7).
    #[serde(alias = "R")]
    pub r: f64,
    /// Wing span B, m; the root sits at R − B (plant-spec §7).
    #[serde(alias = "B")]
    pub b: f64,
    /// Root chord c_R, m.
    #[serde(alias = "c_R")]
    pub c_r: f64,
    /// Tip chord c_T, m.
    #[serde(alias = "c_T")]
    pub c_t: f64,
    /// Air density, kg/m³.
    pub rho: f64,
    /// Kinematic viscosity, m²/s.
    pub nu: f64,
    /// Membrane stiffness scale C_c1 of eq (73), N·m/rad.
    #[serde(alias = "C_c1")]
    pub c_c1: f64,
    /// C_scale1 of eq (72), s²/rad².
    #[serde(alias = "C_scale1")]
    pub c_scale1: f64,
    /// C_move of eq (72).
    #[serde(alias = "C_move")]
    pub c_move: f64,
    /// k1 of eqs (75)–(78).
    pub k1: f64,
    /// σ of the membrane shape function g, rad.
    pub sigma: f64,
    /// μ of the membrane shape function g, rad.
    pub mu: f64,
    /// θ_tat, the taut reference angle of eq (75), rad.
    pub theta_tat: f64,
    /// C_wing = C_Tension · C_wing_ref (eq 79), s.
    #[serde(alias = "C_wing_ref")]
    pub c_wing_ref: f64,
    /// K_motor = k_ref_fac · (J_motor + J_zz)(2π)² · f² (eq 94, plant-spec §5).
    #[serde(alias = "K_ref_fac")]
    pub k_ref_fac: f64,
    /// Keep the −π·K_motor term of wings 2 and 3 in eqs (3)–(9) as a bias torque (plant-spec §2).
    pub preload: bool,
    /// Tandem factor T_Twing = T_wing·(1 + tandem_scale·C_T) (eqs 11–14); 0.01 reads C_T in percent.
    pub tandem_scale: f64,
    /// Enable the tandem interference model (eqs 80–93).
    pub tandem_on: bool,
    /// Clip |C_T| to this many percent (plant-spec §3); `inf` in TOML disables the clip.
    pub tandem_clip: Option<f64>,
    /// Enable the added-mass terms of eq (53).
    pub added_mass: bool,
    /// RK4 substeps per 0.5 ms environment step.
    pub nsub: u32,
}

impl Default for PlantParams {
    fn default() -> Self {
        PlantParams {
            j_motor: 4.97e-7,
            j_zz: 2.4e-7,
            j_yy: 3.0e-8,
            j_yz: 6.0e-8,
            r: 0.095,
            b: 0.085,
            c_r: 0.0355,
            c_t: 0.0355,
            rho: 1.225,
            nu: 1.5e-5,
            c_c1: 4.25e-3,
            c_scale1: 1.0e-4,
            c_move: 2.0,
            k1: 1.0,
            sigma: 1.116,
            mu: 0.0,
            theta_tat: 1.0,
            c_wing_ref: 0.0172,
            k_ref_fac: 0.543,
            preload: true,
            tandem_scale: 0.01,
            tandem_on: true,
            tandem_clip: Some(100.0),
            added_mass: true,
            nsub: 2,
        }
    }
}

/// How far from the modelled bench a parameter may be (a factor, or ± this × its magnitude).
pub const BOUND_FACTOR: f64 = 1000.0;

impl PlantParams {
    /// The spec's parameter set (the default); the conformance vectors are computed with it.
    pub fn spec() -> Self {
        Self::default()
    }

    /// Check every field (finite, signs, within [`BOUND_FACTOR`] of the bench's values); the
    /// error names the first bad one.
    pub fn validate(&self) -> Result<(), PlantError> {
        let positive = [
            ("j_motor", self.j_motor),
            ("j_zz", self.j_zz),
            ("j_yy", self.j_yy),
            ("r", self.r),
            ("b", self.b),
            ("c_r", self.c_r),
            ("c_t", self.c_t),
            ("rho", self.rho),
            ("nu", self.nu),
            ("c_c1", self.c_c1),
            ("k1", self.k1),
            ("sigma", self.sigma),
            ("theta_tat", self.theta_tat),
        ];
        let spec = serde_json::to_value(PlantParams::spec()).unwrap_or_default();
        let spec_of =
            |name: &str| -> f64 { spec.get(name).and_then(|x| x.as_f64()).unwrap_or(1.0) };
        for (name, v) in positive {
            if !v.is_finite() {
                return Err(PlantError::invalid(name, v, "must be finite"));
            }
            if v <= 0.0 {
                return Err(PlantError::invalid(name, v, "must be positive"));
            }
            // Beyond a factor of 1000 from the bench the model describes, it is another machine.
            let s = spec_of(name);
            if v < s / BOUND_FACTOR || v > s * BOUND_FACTOR {
                return Err(PlantError::invalid(
                    name,
                    v,
                    format!("must be within a factor of {BOUND_FACTOR} of the bench's {s}"),
                ));
            }
        }
        let finite = [
            ("j_yz", self.j_yz),
            ("c_scale1", self.c_scale1),
            ("c_move", self.c_move),
            ("mu", self.mu),
            ("c_wing_ref", self.c_wing_ref),
            ("k_ref_fac", self.k_ref_fac),
            ("tandem_scale", self.tandem_scale),
        ];
        for (name, v) in finite {
            let bound = BOUND_FACTOR * spec_of(name).abs().max(1.0);
            if !(v.is_finite() && v.abs() <= bound) {
                return Err(PlantError::invalid(
                    name,
                    v,
                    format!("must be a number within ±{bound}"),
                ));
            }
        }
        if self.b > self.r {
            return Err(PlantError::invalid(
                "b",
                self.b,
                "span must not exceed the tip radius r",
            ));
        }
        if self.c_wing_ref < 0.0 {
            return Err(PlantError::invalid(
                "c_wing_ref",
                self.c_wing_ref,
                "must be non-negative",
            ));
        }
        if self.k_ref_fac < 0.0 {
            return Err(PlantError::invalid(
                "k_ref_fac",
                self.k_ref_fac,
                "must be non-negative",
            ));
        }
        if let Some(c) = self.tandem_clip
            && !(c.is_finite() && c >= 0.0)
        {
            return Err(PlantError::invalid(
                "tandem_clip",
                c,
                "must be a non-negative percentage",
            ));
        }
        if self.nsub == 0 {
            return Err(PlantError::invalid(
                "nsub",
                0.0,
                "needs at least one RK4 substep",
            ));
        }
        let det = (self.j_motor + self.j_zz) * self.j_yy - self.j_yz * self.j_yz;
        if det <= 0.0 {
            return Err(PlantError::invalid(
                "j_yz",
                self.j_yz,
                "mass matrix must be positive definite",
            ));
        }
        Ok(())
    }

    /// M11 = J_motor + J_zz of the per-wing mass matrix (eqs 2–9).
    pub fn m11(&self) -> f64 {
        self.j_motor + self.j_zz
    }
}

/// The TOML file `--params FILE.toml` reads: a `[plant]` table of [`PlantParams`] and an optional
/// `[realism]` table of [`BenchRealism`]. Unknown keys are rejected so a typo is never silently ignored.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantFile {
    pub plant: PlantParams,
    pub realism: BenchRealism,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        PlantParams::default().validate().unwrap();
    }

    #[test]
    fn nan_names_the_field() {
        let p = PlantParams {
            rho: f64::NAN,
            ..Default::default()
        };
        match p.validate() {
            Err(PlantError::InvalidParameter { field, .. }) => assert_eq!(field, "rho"),
            other => panic!("expected invalid rho, got {other:?}"),
        }
    }

    #[test]
    fn partial_toml_keeps_defaults_and_rejects_typos() {
        let f: PlantFile = toml::from_str("[plant]\nC_c1 = 0.005\nnsub = 4\n").unwrap();
        assert_eq!(f.plant.c_c1, 0.005);
        assert_eq!(f.plant.nsub, 4);
        assert_eq!(f.plant.rho, 1.225);
        assert!(toml::from_str::<PlantFile>("[plant]\nrhoo = 1.0\n").is_err());
    }
}
