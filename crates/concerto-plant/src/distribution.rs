//! A distribution of benches: the ranges a real bench's imperfections may take (docs/robustness.md).
//! One draw is a [`BenchRealism`]; a draw is a pure function of a seed and an identity (a worker id,
//! an evaluation bench's index), so every worker of an experiment flies its own bench, the same one
//! after a restart, and an evaluation's benches are the same on every machine.

use std::collections::BTreeMap;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::{BenchRealism, PlantError};

/// `[lo, hi]`, drawn uniformly; a TOML number `x` is the range `[x, x]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(from = "RangeForm", into = "[f64; 2]")]
pub struct Range {
    pub lo: f64,
    pub hi: f64,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum RangeForm {
    Fixed(f64),
    Span([f64; 2]),
}

impl From<RangeForm> for Range {
    fn from(f: RangeForm) -> Self {
        match f {
            RangeForm::Fixed(x) => Range { lo: x, hi: x },
            RangeForm::Span([lo, hi]) => Range { lo, hi },
        }
    }
}

impl From<Range> for [f64; 2] {
    fn from(r: Range) -> Self {
        [r.lo, r.hi]
    }
}

impl Range {
    fn check(&self, field: &str, min: f64, max: f64) -> Result<(), PlantError> {
        for v in [self.lo, self.hi] {
            if !(v.is_finite() && v >= min && v <= max) {
                return Err(PlantError::invalid(
                    field,
                    v,
                    format!("must be a number in [{min}, {max}]"),
                ));
            }
        }
        if self.lo > self.hi {
            return Err(PlantError::invalid(
                field,
                self.lo,
                "the range's low end is above its high end",
            ));
        }
        Ok(())
    }

    fn draw(&self, rng: &mut StdRng) -> f64 {
        if self.lo == self.hi {
            self.lo
        } else {
            rng.random_range(self.lo..=self.hi)
        }
    }
}

/// The imperfections a bench is drawn with. Every field is optional: absent = ideal in that respect.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BenchDistribution {
    /// σ of the Gaussian noise on each measured angle, degrees.
    pub angle_noise_deg: Option<Range>,
    /// Actuation delay in whole 0.5 ms steps (drawn uniformly among the integers of the range).
    pub actuation_delay_steps: Option<[u32; 2]>,
    /// Torque limit |u| ≤ this, N·m.
    pub torque_limit: Option<Range>,
    /// Parameter name → σ of its log-normal perturbation (each bench draws its own factors).
    pub perturb: BTreeMap<String, f64>,
    /// A worker flies a new draw every this many of its env steps, each from rest (a new episode);
    /// absent = one bench for the whole run. An interleaved episode almost never ends by itself
    /// (0 terminations in docs/robustness.md's runs), so the schedule counts env steps, not episodes.
    pub redraw_every_steps: Option<u64>,
    /// The share of draws that are the ideal bench (no noise, delay or limit, the nominal
    /// parameters): with it, randomised training keeps flying the bench it is also scored on.
    /// Absent = 0, and the draws are exactly those of a distribution without the key.
    pub ideal_share: Option<f64>,
}

/// The shortest redraw period: the 2000-step running average of eq (99) needs a whole window.
pub const MIN_REDRAW_STEPS: u64 = 2000;

/// splitmix64: a seed and an identity into one well-mixed seed, so neighbouring identities give
/// unrelated benches.
fn mix(seed: u64, identity: u64) -> u64 {
    let mut z = seed ^ identity.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ 0xbe9c_4d15_7b1d_0a5e;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl BenchDistribution {
    pub fn validate(&self) -> Result<(), PlantError> {
        if let Some(r) = &self.angle_noise_deg {
            r.check("angle_noise_deg", 0.0, crate::bench::MAX_ANGLE_NOISE_DEG)?;
        }
        if let Some(r) = &self.torque_limit {
            r.check(
                "torque_limit",
                f64::MIN_POSITIVE,
                crate::bench::MAX_TORQUE_LIMIT,
            )?;
        }
        if let Some([lo, hi]) = self.actuation_delay_steps
            && lo > hi
        {
            return Err(PlantError::invalid(
                "actuation_delay_steps",
                f64::from(lo),
                "the range's low end is above its high end",
            ));
        }
        if let Some(n) = self.redraw_every_steps
            && n < MIN_REDRAW_STEPS
        {
            return Err(PlantError::invalid(
                "redraw_every_steps",
                n as f64,
                "must be at least 2000 env steps (the running average's window)",
            ));
        }
        if let Some(p) = self.ideal_share
            && !(0.0..=1.0).contains(&p)
        {
            return Err(PlantError::invalid(
                "ideal_share",
                p,
                "must be a share of draws in [0, 1]",
            ));
        }
        // The σs are checked by the BenchRealism every draw produces.
        self.draw(0, 0).validate()
    }

    /// True when every draw is the ideal bench.
    pub fn is_ideal(&self) -> bool {
        let no_imperfection = self.angle_noise_deg.is_none_or(|r| r.hi == 0.0)
            && self.actuation_delay_steps.is_none_or(|[_, hi]| hi == 0)
            && self.torque_limit.is_none()
            && self.perturb.is_empty();
        no_imperfection || self.ideal_share == Some(1.0)
    }

    /// The bench of `identity` under `seed`.
    pub fn draw(&self, seed: u64, identity: u64) -> BenchRealism {
        self.draw_from(mix(seed, identity))
    }

    /// Draw `k` of `identity` under `seed` (`k` = 0 is [`BenchDistribution::draw`]); later draws
    /// are unrelated to each other and to every identity's first draw.
    pub fn redraw(&self, seed: u64, identity: u64, k: u64) -> BenchRealism {
        match k {
            0 => self.draw(seed, identity),
            _ => self.draw_from(mix(mix(seed, identity), k)),
        }
    }

    fn draw_from(&self, stream: u64) -> BenchRealism {
        let mut rng = StdRng::seed_from_u64(stream);
        let realism_seed = rng.random();
        // Only a distribution with an ideal share spends a draw on it, so the others' benches
        // stay what they were.
        if let Some(p) = self.ideal_share
            && rng.random::<f64>() < p
        {
            return BenchRealism {
                seed: realism_seed,
                ..BenchRealism::default()
            };
        }
        BenchRealism {
            seed: realism_seed,
            angle_noise_deg: self.angle_noise_deg.map_or(0.0, |r| r.draw(&mut rng)),
            actuation_delay_steps: self
                .actuation_delay_steps
                .map_or(0, |[lo, hi]| rng.random_range(lo..=hi)),
            torque_limit: self.torque_limit.map(|r| r.draw(&mut rng)),
            perturb: self.perturb.clone(),
        }
    }
}

/// The benches one worker flies over a run: its first draw and, when the distribution says
/// `redraw_every_steps = N`, draw `k` of its identity from env step `k·N` on.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchPlan {
    first: BenchRealism,
    redraws: Option<(BenchDistribution, u64, u64, u64)>,
}

impl BenchPlan {
    /// One bench for the whole run.
    pub fn fixed(bench: BenchRealism) -> BenchPlan {
        BenchPlan {
            first: bench,
            redraws: None,
        }
    }

    /// `identity`'s draws of `dist` under `seed`.
    pub fn drawn(dist: &BenchDistribution, seed: u64, identity: u64) -> BenchPlan {
        BenchPlan {
            first: dist.draw(seed, identity),
            redraws: dist
                .redraw_every_steps
                .map(|every| (dist.clone(), seed, identity, every.max(1))),
        }
    }

    /// The bench the run starts on.
    pub fn first(&self) -> &BenchRealism {
        &self.first
    }

    /// The bench to fly from `env_steps` on, when a redraw falls exactly there.
    pub fn redraw_at(&self, env_steps: u64) -> Option<BenchRealism> {
        let (dist, seed, identity, every) = self.redraws.as_ref()?;
        (env_steps > 0 && env_steps.is_multiple_of(*every))
            .then(|| dist.redraw(*seed, *identity, env_steps / every))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    impl BenchDistribution {
        fn from_toml(text: &str) -> Result<Self, String> {
            let d: BenchDistribution = toml::from_str(text).map_err(|e| e.to_string())?;
            d.validate().map_err(|e| e.to_string())?;
            Ok(d)
        }
    }

    const MIX: &str = "angle_noise_deg = [0.0, 0.2]\nactuation_delay_steps = [0, 1]\ntorque_limit = 0.5\n[perturb]\nj_motor = 0.1\nmu = 0.1\n";

    #[test]
    fn draws_are_a_function_of_seed_and_identity_within_the_ranges() {
        let d = BenchDistribution::from_toml(MIX).unwrap();
        assert_eq!(d.draw(7, 3), d.draw(7, 3));
        assert_ne!(d.draw(7, 3), d.draw(7, 4));
        assert_ne!(d.draw(7, 3), d.draw(8, 3));
        let mut delays = [0; 2];
        for i in 0..200 {
            let b = d.draw(7, i);
            assert!((0.0..=0.2).contains(&b.angle_noise_deg));
            assert_eq!(b.torque_limit, Some(0.5));
            delays[b.actuation_delay_steps as usize] += 1;
            assert_eq!(b.perturb.len(), 2);
        }
        assert!(delays[0] > 50 && delays[1] > 50, "{delays:?}");
        assert!(!d.is_ideal());
        assert!(BenchDistribution::default().is_ideal());
    }

    #[test]
    fn a_plan_redraws_on_its_period_only_and_reproducibly() {
        let mut d = BenchDistribution::from_toml(MIX).unwrap();
        let fixed = BenchPlan::drawn(&d, 7, 3);
        assert_eq!(fixed.first(), &d.draw(7, 3));
        assert!((0..50_000).all(|n| fixed.redraw_at(n).is_none()));
        d.redraw_every_steps = Some(5000);
        let plan = BenchPlan::drawn(&d, 7, 3);
        assert_eq!(
            plan.first(),
            &d.draw(7, 3),
            "the first draw is the fixed plan's"
        );
        let at: Vec<u64> = (0..20_001)
            .filter(|&n| plan.redraw_at(n).is_some())
            .collect();
        assert_eq!(at, [5000, 10_000, 15_000, 20_000]);
        let second = plan.redraw_at(5000).unwrap();
        assert_eq!(
            Some(second.clone()),
            BenchPlan::drawn(&d, 7, 3).redraw_at(5000)
        );
        assert_ne!(&second, plan.first());
        assert_ne!(second, plan.redraw_at(10_000).unwrap());
        // Another identity's first draw is not a later draw of this one.
        assert!((0..64).all(|i| d.draw(7, i) != second));
    }

    /// An ideal share turns that share of draws into the ideal bench and leaves the rest in the
    /// ranges; a share of 0 draws other benches than no share (it spends a draw), 1 only ideal ones.
    #[test]
    fn an_ideal_share_mixes_in_the_ideal_bench() {
        let mut d = BenchDistribution::from_toml(MIX).unwrap();
        let plain: Vec<BenchRealism> = (0..400).map(|i| d.draw(7, i)).collect();
        d.ideal_share = Some(0.25);
        let ideal = (0..400)
            .map(|i| d.draw(7, i))
            .filter(|b| {
                let is = b.angle_noise_deg == 0.0
                    && b.actuation_delay_steps == 0
                    && b.torque_limit.is_none()
                    && b.perturb.is_empty();
                assert!(is || b.torque_limit == Some(0.5), "{b:?}");
                is
            })
            .count();
        assert!((70..=130).contains(&ideal), "{ideal} of 400 ideal");
        assert_eq!(d.draw(7, 3), d.draw(7, 3));
        d.ideal_share = None;
        assert_eq!((0..400).map(|i| d.draw(7, i)).collect::<Vec<_>>(), plain);
        d.ideal_share = Some(1.0);
        assert!(d.is_ideal());
        assert!((0..50).all(|i| d.draw(7, i).perturb.is_empty()));
    }

    #[test]
    fn bad_distributions_say_what_is_wrong() {
        for (text, needle) in [
            ("angle_noise_deg = [0.3, 0.1]", "low end"),
            ("angle_noise_deg = -1.0", "angle_noise_deg"),
            ("torque_limit = 0.0", "torque_limit"),
            ("actuation_delay_steps = [2, 1]", "actuation_delay_steps"),
            ("[perturb]\nmu = -0.1", "perturb.mu"),
            ("noise = 1", "unknown field"),
            ("redraw_every_steps = 100", "redraw_every_steps"),
            ("ideal_share = 1.5", "ideal_share"),
        ] {
            let e = BenchDistribution::from_toml(text).unwrap_err();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }
}
