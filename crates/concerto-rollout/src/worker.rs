//! One worker's loop, one 0.5 ms step per call: the slot owner acts, the plant advances, and every
//! pair (policy slot → next policy slot) becomes a [`Transition`].

use concerto_control::{ClosedLoop, EpisodeStats, EpisodeSummary, Schedule, SimBench, SlotOwner};
use concerto_plant::{
    BenchPlan, BenchRealism, Condition, PerWing, PlantParams, RealisticBench, Reference,
    TandemWingPlant,
};
use concerto_policy::Policy;
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::{Flight, ObservationBuilder, RolloutConfig, RolloutError, Transition};

/// What one step did, for the caller's running averages.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlotReport {
    /// The worker's step counter (over all episodes).
    pub env_step: u64,
    pub owner: SlotOwner,
    pub overridden: bool,
    /// r = ¼Σ|E_i| after the step (rad).
    pub cost: f64,
    pub errors: PerWing,
    pub terminated: bool,
    /// This step was the first on a new draw of the worker's bench plan (flown from rest).
    pub redrawn: bool,
}

/// A policy slot whose transition is not complete yet.
#[derive(Debug, Clone)]
struct Pending {
    obs: Vec<f32>,
    action: Vec<f32>,
    cost_sum: f64,
    steps: u32,
    version: u64,
}

/// A simulated bench under the interleaved controller with a local policy copy.
#[derive(Debug)]
pub struct Worker {
    id: u32,
    cfg: RolloutConfig,
    condition: Condition,
    params: PlantParams,
    plan: BenchPlan,
    bench: BenchRealism,
    /// The worker's env step `bench` was first flown at.
    bench_from: u64,
    cl: ClosedLoop<SimBench>,
    obs: ObservationBuilder,
    policy: Option<(Policy, u64)>,
    rng: StdRng,
    pending: Option<Pending>,
    obs_buf: Vec<f32>,
    env_steps: u64,
    terminations: u64,
    overrides: u64,
}

/// Build the loop a worker (or an evaluation, or `simulate --policy`) runs: the bench under
/// `cfg`'s schedule (interleaved with the classical partner and the supervisor, or the policy alone).
pub fn build_loop(
    cfg: &RolloutConfig,
    condition: &Condition,
    params: &PlantParams,
    realism: &BenchRealism,
) -> Result<ClosedLoop<SimBench>, RolloutError> {
    let params = realism.perturb_params(params)?;
    let plant = RealisticBench::new(TandemWingPlant::new(&params, condition)?, realism.clone())?;
    let reference = Reference::new(condition);
    let (schedule, classical, supervisor) = match cfg.classical() {
        Some(c) => (Schedule::Interleaved, Some(c.pid()?), cfg.supervisor()),
        None => (Schedule::PolicyOnly, None, None),
    };
    Ok(ClosedLoop::new(
        plant, reference, schedule, classical, supervisor,
    )?)
}

impl Worker {
    pub fn new(
        id: u32,
        cfg: &RolloutConfig,
        condition: &Condition,
        params: &PlantParams,
        plan: &BenchPlan,
        seed: u64,
    ) -> Result<Self, RolloutError> {
        if !(cfg.torque_scale.is_finite() && cfg.torque_scale > 0.0) {
            return Err(RolloutError::Invalid {
                field: "torque_scale",
                reason: format!("must be positive, got {}", cfg.torque_scale),
            });
        }
        let cl = build_loop(cfg, condition, params, plan.first())?;
        let obs = ObservationBuilder::new(cfg.layout(), cl.reference(), cfg.torque_scale);
        Ok(Worker {
            id,
            cfg: cfg.clone(),
            condition: *condition,
            params: params.clone(),
            plan: plan.clone(),
            bench: plan.first().clone(),
            bench_from: 0,
            cl,
            obs,
            policy: None,
            rng: StdRng::seed_from_u64(seed ^ (u64::from(id) << 32) ^ 0x5eed_0fc0_ce27),
            pending: None,
            obs_buf: Vec::new(),
            env_steps: 0,
            terminations: 0,
            overrides: 0,
        })
    }

    pub fn id(&self) -> u32 {
        self.id
    }

    /// The bench this worker flies now (its plan's latest draw), and the env step of this worker
    /// it was first flown at.
    pub fn bench(&self) -> (&BenchRealism, u64) {
        (&self.bench, self.bench_from)
    }

    /// Swap the local actor (between slots, never during one).
    pub fn set_policy(&mut self, policy: Policy, version: u64) {
        self.policy = Some((policy, version));
    }

    /// The version of the actor this worker runs (None before the first one arrived).
    pub fn policy_version(&self) -> Option<u64> {
        self.policy.as_ref().map(|(_, v)| *v)
    }

    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    pub fn terminations(&self) -> u64 {
        self.terminations
    }

    /// Policy slots where the safety supervisor held the classical command instead.
    pub fn overrides(&self) -> u64 {
        self.overrides
    }

    /// One 0.5 ms step. Completed transitions are appended to `out`. Without a policy the classical
    /// controller still runs and the policy slot applies zero torque (no transition is recorded).
    pub fn step(&mut self, out: &mut Vec<Transition>) -> Result<SlotReport, RolloutError> {
        // A redraw falls before the step it starts, so a run never ends on an unflown draw.
        let redraw = self.plan.redraw_at(self.env_steps);
        let redrawn = redraw.is_some();
        if let Some(bench) = redraw {
            self.fly_on(bench)?;
        }
        let k = self.cl.step_index();
        let mut torque = [0.0; 4];
        if self.cl.next_owner() == SlotOwner::Policy {
            self.obs.build(k, self.cl.reference(), &mut self.obs_buf);
            if let Some(p) = self.pending.take() {
                out.push(finish(p, self.obs_buf.clone(), false));
            }
            if let Some((policy, version)) = &self.policy {
                let a = policy.act(&self.obs_buf, Some(&mut self.rng));
                torque = a.map(|v| f64::from(v) * self.cfg.torque_scale);
                self.pending = Some(Pending {
                    obs: self.obs_buf.clone(),
                    action: a.to_vec(),
                    cost_sum: 0.0,
                    steps: 0,
                    version: *version,
                });
            }
        }
        let o = self.cl.step(torque)?;
        self.env_steps += 1;
        if o.overridden {
            self.overrides += 1;
            self.pending = None;
        }
        self.obs.record(o.torque, self.cl.measure().phi, o.errors);
        if let Some(p) = self.pending.as_mut() {
            p.cost_sum += if self.cfg.reward_from_truth {
                o.true_cost
            } else {
                o.cost
            };
            p.steps += 1;
        }
        if o.terminated {
            self.terminations += 1;
            if let Some(p) = self.pending.take() {
                self.obs
                    .build(k + 1, self.cl.reference(), &mut self.obs_buf);
                out.push(finish(p, self.obs_buf.clone(), true));
            }
            tracing::debug!(
                worker = self.id,
                env_step = self.env_steps,
                "episode terminated, bench reset"
            );
            self.cl.reset();
            self.obs.reset(self.cl.measure().phi);
        }
        Ok(SlotReport {
            env_step: self.env_steps,
            owner: o.owner,
            overridden: o.overridden,
            cost: o.cost,
            errors: o.errors,
            terminated: o.terminated,
            redrawn,
        })
    }

    /// The next episode starts from rest on `bench`. The policy slot in flight is dropped: its
    /// next observation would come from another bench (a truncation, not a terminal state).
    fn fly_on(&mut self, bench: BenchRealism) -> Result<(), RolloutError> {
        tracing::info!(
            worker = self.id,
            env_step = self.env_steps,
            ?bench,
            "bench redrawn"
        );
        self.cl = build_loop(&self.cfg, &self.condition, &self.params, &bench)?;
        self.obs = ObservationBuilder::new(
            self.cfg.layout(),
            self.cl.reference(),
            self.cfg.torque_scale,
        );
        self.pending = None;
        self.bench = bench;
        self.bench_from = self.env_steps;
        Ok(())
    }
}

fn finish(p: Pending, next_obs: Vec<f32>, done: bool) -> Transition {
    let steps = p.steps.max(1) as f64;
    Transition {
        obs: p.obs,
        action: p.action,
        reward: (-(p.cost_sum / steps)) as f32,
        next_obs,
        done,
        policy_version: p.version,
    }
}

/// The deterministic policy (tanh of the mean) from a fresh start, scored as the baselines are:
/// the mean of r over steps 1000..`steps` (`eval_avg_reward` of summary.json).
pub fn evaluate(
    policy: &Policy,
    cfg: &RolloutConfig,
    condition: &Condition,
    params: &PlantParams,
    realism: &BenchRealism,
    steps: u64,
) -> Result<EpisodeSummary, RolloutError> {
    let cl = build_loop(cfg, condition, params, realism)?;
    let mut flight = Flight::new(cl, cfg.layout(), cfg.torque_scale, Some(policy));
    let mut stats = EpisodeStats::table3(steps);
    for _ in 0..steps {
        let o = flight.step()?;
        stats.record(&o);
        if o.terminated {
            break;
        }
    }
    Ok(stats.summary())
}

#[cfg(test)]
mod tests {
    use concerto_plant::NamedCondition;
    use concerto_policy::{ActorKind, ActorSpec};

    use super::*;

    /// The rewards of `steps` env steps on `bench` with a fixed random policy.
    fn rewards(cfg: &RolloutConfig, bench: BenchRealism, steps: usize) -> Vec<f32> {
        let condition = NamedCondition::Hz20Standard.condition().unwrap();
        let params = PlantParams::default();
        let plan = BenchPlan::fixed(bench);
        let mut w = Worker::new(0, cfg, &condition, &params, &plan, 5).unwrap();
        let spec = ActorSpec {
            layout: cfg.layout(),
            act_dim: 4,
            kind: ActorKind::Mlp,
            mlp_hidden: vec![8],
            concerto_hidden: 4,
            log_std_min: -5.0,
            log_std_max: 2.0,
        };
        let weights = spec.init_weights(&mut StdRng::seed_from_u64(1));
        w.set_policy(Policy::from_weights(&spec, &weights).unwrap(), 1);
        let mut out = Vec::new();
        for _ in 0..steps {
            w.step(&mut out).unwrap();
        }
        out.iter().map(|t| t.reward).collect()
    }

    #[test]
    fn reward_from_truth_leaves_out_only_the_sensor_noise() {
        let truth = RolloutConfig {
            reward_from_truth: true,
            ..Default::default()
        };
        let measured = RolloutConfig::default();
        // Without noise the truth is the measurement: the same transitions, bit for bit.
        let ideal = BenchRealism::default();
        let a = rewards(&measured, ideal.clone(), 400);
        assert_eq!(a.len(), 199);
        assert_eq!(a, rewards(&truth, ideal, 400));
        // With noise the two differ by at most the noise: ||e + n| − |e|| ≤ |n| on every wing,
        // whose mean is 0.8 σ.
        let noisy = BenchRealism {
            angle_noise_deg: 0.5,
            seed: 3,
            ..Default::default()
        };
        let m = rewards(&measured, noisy.clone(), 400);
        let t = rewards(&truth, noisy, 400);
        assert_eq!(m.len(), t.len());
        let gap = m
            .iter()
            .zip(&t)
            .map(|(a, b)| f64::from((a - b).abs()))
            .sum::<f64>()
            / m.len() as f64;
        let sigma = 0.5 * concerto_plant::DEG;
        assert!(gap > 0.0 && gap < 0.8 * sigma, "gap {gap}, σ {sigma}");
    }
}
