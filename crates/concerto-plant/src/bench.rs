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
    /// truncated to ±[`PERTURB_Z_LIMIT`] (log-normal, so a positive parameter stays positive, and
    /// bounded, so every factor a bench can draw is known when the spec is checked).
    pub perturb: BTreeMap<String, f64>,
}

/// Largest σ of noise on a measured angle, degrees (an encoder's is a small fraction of one).
pub const MAX_ANGLE_NOISE_DEG: f64 = 5.0;
/// Largest σ of a parameter's log-normal perturbation (a factor of e^±4 at the truncation).
pub const MAX_PERTURB_SIGMA: f64 = 1.0;
/// |z| of a perturbation draw is at most this many σ.
pub const PERTURB_Z_LIMIT: f64 = 4.0;
/// Most parameters one bench may perturb (every corner of their ranges is checked: 2^n).
pub const MAX_PERTURBED: usize = 12;
/// Largest torque limit, N·m (the plant's torques are far below it).
pub const MAX_TORQUE_LIMIT: f64 = 100.0;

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
        if !(self.angle_noise_deg.is_finite()
            && (0.0..=MAX_ANGLE_NOISE_DEG).contains(&self.angle_noise_deg))
        {
            return Err(PlantError::invalid(
                "realism.angle_noise_deg",
                self.angle_noise_deg,
                format!("must be a σ in [0, {MAX_ANGLE_NOISE_DEG}] degrees"),
            ));
        }
        if let Some(l) = self.torque_limit
            && !(l.is_finite() && l > 0.0 && l <= MAX_TORQUE_LIMIT)
        {
            return Err(PlantError::invalid(
                "realism.torque_limit",
                l,
                format!("must be in (0, {MAX_TORQUE_LIMIT}] N·m"),
            ));
        }
        if self.perturb.len() > MAX_PERTURBED {
            return Err(PlantError::invalid(
                "realism.perturb",
                self.perturb.len() as f64,
                format!("at most {MAX_PERTURBED} parameters may be perturbed"),
            ));
        }
        for (k, s) in &self.perturb {
            if !(s.is_finite() && (0.0..=MAX_PERTURB_SIGMA).contains(s)) {
                return Err(PlantError::invalid(
                    format!("realism.perturb.{k}"),
                    *s,
                    format!("must be a σ in [0, {MAX_PERTURB_SIGMA}]"),
                ));
            }
        }
        Ok(())
    }

    /// Every parameter set a bench with these σs can draw is a valid plant: each corner of the
    /// perturbed parameters' ranges (factors e^(±σ·PERTURB_Z_LIMIT)) is checked, names included.
    pub fn check_perturbation_range(&self, params: &PlantParams) -> Result<(), PlantError> {
        self.validate()?;
        let names: Vec<(&String, f64)> = self.perturb.iter().map(|(k, s)| (k, *s)).collect();
        for corner in 0u32..(1 << names.len()) {
            let factors = names
                .iter()
                .enumerate()
                .map(|(i, (name, sigma))| {
                    let sign = if corner >> i & 1 == 1 { 1.0 } else { -1.0 };
                    ((*name).clone(), (sign * sigma * PERTURB_Z_LIMIT).exp())
                })
                .collect();
            self.perturb_with(params, &factors)?;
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
                let z = z.clamp(-PERTURB_Z_LIMIT, PERTURB_Z_LIMIT);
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
        self.perturb_with(params, &self.perturbation_factors())
    }

    /// `params` with each named parameter times its factor.
    fn perturb_with(
        &self,
        params: &PlantParams,
        factors: &BTreeMap<String, f64>,
    ) -> Result<PlantParams, PlantError> {
        let mut value = serde_json::to_value(params)
            .map_err(|_| PlantError::UnknownPerturbation(String::new()))?;
        let map = value
            .as_object_mut()
            .ok_or_else(|| PlantError::UnknownPerturbation(String::new()))?;
        for (name, &factor) in factors {
            let v = map.get_mut(name).and_then(|v| v.as_f64().map(|x| (v, x)));
            let Some((slot, x)) = v else {
                return Err(PlantError::UnknownPerturbation(name.clone()));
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
