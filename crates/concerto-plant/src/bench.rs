//! Bench realism: what separates a real bench from the paper's ideal simulation. All off by default so
//! the paper's numbers stay reproducible; every random draw comes from `seed`.

use std::collections::{BTreeMap, VecDeque};

use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::{DEG, Measurement, PerWing, Plant, PlantError, PlantParams};

/// Sensor noise, actuation delay, torque limit and parameter perturbation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BenchRealism {
    /// Seed of every draw below.
    pub seed: u64,
    /// Standard deviation of Gaussian noise on each measured flapping angle, degrees.
    pub angle_noise_deg: f64,
    /// The torque applied at step k is the one commanded at step k − delay (whole 0.5 ms steps).
    pub actuation_delay_steps: u32,
    /// Motor torque limit |u| ≤ this, N·m.
    pub torque_limit: Option<f64>,
    /// Multiplicative perturbation: parameter name → σ; the parameter is scaled by exp(σ·z), z ~ N(0, 1)
    /// (log-normal, so a positive parameter stays positive).
    pub perturb: BTreeMap<String, f64>,
}

impl Default for BenchRealism {
    fn default() -> Self {
        BenchRealism {
            seed: 0,
            angle_noise_deg: 0.0,
            actuation_delay_steps: 0,
            torque_limit: None,
            perturb: BTreeMap::new(),
        }
    }
}

impl BenchRealism {
    /// True when nothing is enabled (the paper's ideal bench).
    pub fn is_ideal(&self) -> bool {
        self.angle_noise_deg == 0.0
            && self.actuation_delay_steps == 0
            && self.torque_limit.is_none()
            && self.perturb.is_empty()
    }

    pub fn validate(&self) -> Result<(), PlantError> {
        if !(self.angle_noise_deg.is_finite() && self.angle_noise_deg >= 0.0) {
            return Err(PlantError::invalid(
                "realism.angle_noise_deg",
                self.angle_noise_deg,
                "must be a non-negative number",
            ));
        }
        if let Some(l) = self.torque_limit
            && !(l.is_finite() && l > 0.0)
        {
            return Err(PlantError::invalid(
                "realism.torque_limit",
                l,
                "must be positive",
            ));
        }
        for (k, s) in &self.perturb {
            if !(s.is_finite() && *s >= 0.0) {
                return Err(PlantError::invalid(
                    format!("realism.perturb.{k}"),
                    *s,
                    "must be a non-negative σ",
                ));
            }
        }
        Ok(())
    }

    /// The factor exp(σ·z) each perturbed parameter is scaled by, drawn in name order from a
    /// generator seeded with `seed` (what [`Self::perturb_params`] applies; reports show it).
    pub fn perturbation_factors(&self) -> BTreeMap<String, f64> {
        let mut rng = StdRng::seed_from_u64(self.seed ^ 0x9e37_79b9_7f4a_7c15);
        self.perturb
            .iter()
            .map(|(name, sigma)| {
                let z: f64 = StandardNormal.sample(&mut rng);
                (name.clone(), (sigma * z).exp())
            })
            .collect()
    }

    /// Apply the multiplicative perturbation to `params` (names as in the `[plant]` table): each
    /// named parameter times its [`Self::perturbation_factors`] factor.
    pub fn perturb_params(&self, params: &PlantParams) -> Result<PlantParams, PlantError> {
        self.validate()?;
        if self.perturb.is_empty() {
            return Ok(params.clone());
        }
        let mut value = serde_json::to_value(params)
            .map_err(|_| PlantError::UnknownPerturbation(String::new()))?;
        let map = value
            .as_object_mut()
            .ok_or_else(|| PlantError::UnknownPerturbation(String::new()))?;
        for (name, factor) in self.perturbation_factors() {
            let v = map.get_mut(&name).and_then(|v| v.as_f64().map(|x| (v, x)));
            let Some((slot, x)) = v else {
                return Err(PlantError::UnknownPerturbation(name));
            };
            *slot = serde_json::json!(x * factor);
        }
        let out: PlantParams = serde_json::from_value(value)
            .map_err(|_| PlantError::UnknownPerturbation(String::new()))?;
        out.validate()?;
        Ok(out)
    }
}

/// Wraps any [`Plant`] with sensor noise, actuation delay and a torque limit.
#[derive(Debug, Clone)]
pub struct RealisticBench<P> {
    inner: P,
    realism: BenchRealism,
    rng: StdRng,
    pending: VecDeque<PerWing>,
    measured: Measurement,
}

impl<P: Plant> RealisticBench<P> {
    pub fn new(inner: P, realism: BenchRealism) -> Result<Self, PlantError> {
        realism.validate()?;
        let rng = StdRng::seed_from_u64(realism.seed);
        let pending =
            std::iter::repeat_n([0.0; 4], realism.actuation_delay_steps as usize).collect();
        let measured = inner.measure();
        let mut b = RealisticBench {
            inner,
            realism,
            rng,
            pending,
            measured,
        };
        b.measured = b.noisy(measured);
        Ok(b)
    }

    pub fn inner(&self) -> &P {
        &self.inner
    }

    fn noisy(&mut self, mut m: Measurement) -> Measurement {
        let s = self.realism.angle_noise_deg * DEG;
        if s > 0.0 {
            for phi in &mut m.phi {
                let z: f64 = StandardNormal.sample(&mut self.rng);
                *phi += s * z;
            }
        }
        m
    }
}

impl<P: Plant> Plant for RealisticBench<P> {
    fn measure(&self) -> Measurement {
        self.measured
    }

    fn truth(&self) -> Measurement {
        self.inner.truth()
    }

    fn apply_torque(&mut self, torque: PerWing) {
        let limited = match self.realism.torque_limit {
            Some(l) => torque.map(|u| u.clamp(-l, l)),
            None => torque,
        };
        self.pending.push_back(limited);
        let now = self.pending.pop_front().unwrap_or(limited);
        self.inner.apply_torque(now);
    }

    fn advance(&mut self) -> Result<(), PlantError> {
        self.inner.advance()?;
        let m = self.inner.measure();
        self.measured = self.noisy(m);
        Ok(())
    }

    fn steps(&self) -> u64 {
        self.inner.steps()
    }

    fn reset(&mut self) {
        self.inner.reset();
        self.pending =
            std::iter::repeat_n([0.0; 4], self.realism.actuation_delay_steps as usize).collect();
        let m = self.inner.measure();
        self.measured = self.noisy(m);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{NamedCondition, TandemWingPlant};

    fn plant() -> TandemWingPlant {
        TandemWingPlant::new(
            &PlantParams::default(),
            &NamedCondition::Hz40Standard.condition().unwrap(),
        )
        .unwrap()
    }

    #[test]
    fn ideal_bench_is_transparent() {
        let mut a = plant();
        let mut b = RealisticBench::new(plant(), BenchRealism::default()).unwrap();
        for k in 0..50 {
            let u = [0.01 * k as f64, -0.02, 0.03, 0.0];
            a.apply_torque(u);
            b.apply_torque(u);
            a.advance().unwrap();
            b.advance().unwrap();
        }
        assert_eq!(a.measure(), b.measure());
    }

    #[test]
    fn delay_shifts_torque_by_whole_steps() {
        let r = BenchRealism {
            actuation_delay_steps: 2,
            ..Default::default()
        };
        let mut b = RealisticBench::new(plant(), r).unwrap();
        b.apply_torque([0.1; 4]);
        b.advance().unwrap();
        b.apply_torque([0.0; 4]);
        b.advance().unwrap();
        // Two steps of zero torque so far: only the preload has acted, identical to an unforced plant.
        let mut free = plant();
        free.advance().unwrap();
        free.advance().unwrap();
        assert_eq!(b.measure(), free.measure());
    }

    #[test]
    fn noise_is_seeded() {
        let r = BenchRealism {
            angle_noise_deg: 0.5,
            seed: 7,
            ..Default::default()
        };
        let mut a = RealisticBench::new(plant(), r.clone()).unwrap();
        let mut b = RealisticBench::new(plant(), r).unwrap();
        a.advance().unwrap();
        b.advance().unwrap();
        assert_eq!(a.measure(), b.measure());
        assert_ne!(a.measure(), a.inner().measure());
        // The truth is the noiseless plant, which the ideal simulator's truth equals.
        let mut free = plant();
        free.advance().unwrap();
        assert_eq!(a.truth(), free.measure());
        assert_eq!(free.truth(), free.measure());
    }

    #[test]
    fn perturbation_scales_named_fields_only() {
        let mut r = BenchRealism::default();
        r.perturb.insert("c_c1".into(), 0.1);
        let p = r.perturb_params(&PlantParams::default()).unwrap();
        assert_ne!(p.c_c1, PlantParams::default().c_c1);
        assert_eq!(p.rho, PlantParams::default().rho);
        // The reported factor is the one applied, and the same for the same seed.
        r.perturb.insert("mu".into(), 0.1);
        let f = r.perturbation_factors();
        let p = r.perturb_params(&PlantParams::default()).unwrap();
        assert_eq!(p.c_c1, PlantParams::default().c_c1 * f["c_c1"]);
        assert_eq!(p.mu, PlantParams::default().mu * f["mu"]);
        assert_eq!(f, r.perturbation_factors());
        r.perturb.remove("mu");
        r.perturb.insert("no_such".into(), 0.1);
        assert!(
            matches!(r.perturb_params(&PlantParams::default()), Err(PlantError::UnknownPerturbation(n)) if n == "no_such")
        );
    }
}
