//! One bench under one schedule: the loop that samples the error at the start of each 0.5 ms step,
//! lets the slot owner act, advances the plant and scores the step (eq 98, λ = ¼).

use concerto_plant::{DAMAGE_LIMIT_RAD, DEG, DT, Measurement, PerWing, Plant, Reference};

use crate::{ControlError, Pid, PidGains, Schedule, SlotOwner};

/// Keeps the policy away from the damage limit (this goes beyond the paper, which relies on
/// interleaving alone). On a policy slot where some tracking error E_i, or its linear prediction
/// E_i + Ė_i·`horizon_s` (Ė_i = φ̇_ref,i − φ̇_i, from the measured rate), exceeds `threshold_rad`,
/// the supervisor's own PD law u_i = K_P·E_i + K_D·Ė_i replaces the policy's torque on that slot.
///
/// Why these parts (measured by `tests/supervisor.rs` against saturated adversarial policies on
/// all four conditions with PID, PI and PD partners): a check on E alone reacts too late at 60 Hz,
/// where a wing moves several degrees per 0.5 ms step (peak 103–113°); holding the classical
/// controller's last command instead of braking fails with the undamped PI partner (peak 94°);
/// the PD brake with the prediction keeps the peak at 73°. The brake uses Ė from the measured
/// rate, not a finite difference, so it acts on the first overridden slot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetySupervisor {
    pub threshold_rad: f64,
    /// Look-ahead of the prediction, s (0 = react to E alone).
    pub horizon_s: f64,
    /// K_P of the brake, N·m/rad.
    pub brake_p: f64,
    /// K_D of the brake, N·m·s/rad.
    pub brake_d: f64,
}

impl SafetySupervisor {
    /// Threshold 60°, look-ahead 2 ms, brake gains = Table 2's P and D.
    pub const DEFAULT: SafetySupervisor = SafetySupervisor {
        threshold_rad: 60.0 * DEG,
        horizon_s: 2e-3,
        brake_p: PidGains::TABLE2.p,
        brake_d: PidGains::TABLE2.d,
    };

    /// The brake torque for errors `e` and error rates `e_dot`.
    pub fn brake(&self, e: &PerWing, e_dot: &PerWing) -> PerWing {
        std::array::from_fn(|i| self.brake_p * e[i] + self.brake_d * e_dot[i])
    }

    /// Whether the policy must yield this slot, given errors `e` and error rates `e_dot`.
    pub fn must_override(&self, e: &PerWing, e_dot: &PerWing) -> bool {
        e.iter().zip(e_dot).any(|(&v, &d)| {
            v.abs() > self.threshold_rad || (v + d * self.horizon_s).abs() > self.threshold_rad
        })
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Index of the step just taken (the torque acted over [k·dt, (k+1)·dt]).
    pub step: u64,
    /// Who owned the slot (after any supervisor override).
    pub owner: SlotOwner,
    /// Whether the supervisor replaced the policy's torque (with its brake).
    pub overridden: bool,
    /// Torque that acted, N·m.
    pub torque: PerWing,
    /// Tracking errors E_i = φ_ref,i − φ_i after the step, rad.
    pub errors: PerWing,
    /// r = ¼ Σ|E_i| after the step (eq 98 with λ = ¼; the paper's cost, lower is better).
    pub cost: f64,
    /// The same cost on the bench's true angles ([`Plant::truth`]): what the wings did, free of
    /// the sensor noise that `cost` carries on a noisy simulated bench (equal to `cost` otherwise).
    pub true_cost: f64,
    /// Some |E_i| passed 90°: the episode ends (termination, not truncation).
    pub terminated: bool,
}

/// A plant, its reference, a schedule and the classical controller.
#[derive(Debug, Clone)]
pub struct ClosedLoop<P> {
    plant: P,
    reference: Reference,
    schedule: Schedule,
    classical: Option<Pid>,
    supervisor: Option<SafetySupervisor>,
    ended_at: Option<u64>,
}

impl<P: Plant> ClosedLoop<P> {
    /// `classical` must be present when the schedule uses it.
    pub fn new(
        plant: P,
        reference: Reference,
        schedule: Schedule,
        classical: Option<Pid>,
        supervisor: Option<SafetySupervisor>,
    ) -> Result<Self, ControlError> {
        if schedule.uses_classical() && classical.is_none() {
            return Err(ControlError::Invalid {
                field: "controller",
                reason: format!("schedule {schedule:?} needs a classical controller"),
            });
        }
        Ok(ClosedLoop {
            plant,
            reference,
            schedule,
            classical,
            supervisor,
            ended_at: None,
        })
    }

    /// Index of the next step.
    pub fn step_index(&self) -> u64 {
        self.plant.steps()
    }

    /// Time at the start of the next step, s.
    pub fn time(&self) -> f64 {
        self.plant.steps() as f64 * DT
    }

    /// Owner of the next slot per the schedule (before any supervisor override).
    pub fn next_owner(&self) -> SlotOwner {
        self.schedule.owner(self.plant.steps())
    }

    pub fn schedule(&self) -> Schedule {
        self.schedule
    }

    pub fn measure(&self) -> Measurement {
        self.plant.measure()
    }

    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    pub fn plant(&self) -> &P {
        &self.plant
    }

    /// Tracking errors at the start of the next step.
    pub fn errors_now(&self) -> PerWing {
        let r = self.reference.angles(self.time());
        let m = self.plant.measure();
        std::array::from_fn(|i| r[i] - m.phi[i])
    }

    /// Take one 0.5 ms step. `policy_torque` is used only if the slot belongs to the policy.
    pub fn step(&mut self, policy_torque: PerWing) -> Result<StepOutcome, ControlError> {
        if let Some(k) = self.ended_at {
            return Err(ControlError::EpisodeOver(k));
        }
        let k = self.plant.steps();
        let e = self.errors_now();
        let mut owner = self.schedule.owner(k);
        let mut overridden = false;
        let mut brake = [0.0; 4];
        if owner == SlotOwner::Policy
            && let Some(s) = self.supervisor
            && self.classical.is_some()
        {
            let rate = self.reference.rates(self.time());
            let m = self.plant.measure();
            let e_dot: PerWing = std::array::from_fn(|i| rate[i] - m.phi_dot[i]);
            overridden = s.must_override(&e, &e_dot);
            brake = s.brake(&e, &e_dot);
        }
        let torque = match owner {
            SlotOwner::Classical => {
                let pid = self.classical.as_mut().ok_or(ControlError::Invalid {
                    field: "controller",
                    reason: "missing".into(),
                })?;
                pid.update(e)
            }
            SlotOwner::Policy if overridden => {
                owner = SlotOwner::Classical;
                brake
            }
            SlotOwner::Policy => policy_torque,
            SlotOwner::Empty => [0.0; 4],
        };
        self.plant.apply_torque(torque);
        self.plant.advance()?;
        let r = self.reference.angles(self.time());
        let m = self.plant.measure();
        let errors: PerWing = std::array::from_fn(|i| r[i] - m.phi[i]);
        let cost = 0.25 * errors.iter().map(|v| v.abs()).sum::<f64>();
        let truth = self.plant.truth().phi;
        let true_cost = 0.25 * (0..4).map(|i| (r[i] - truth[i]).abs()).sum::<f64>();
        let terminated = errors.iter().any(|v| v.abs() > DAMAGE_LIMIT_RAD);
        if terminated {
            self.ended_at = Some(k + 1);
        }
        Ok(StepOutcome {
            step: k,
            owner,
            overridden,
            torque,
            errors,
            cost,
            true_cost,
            terminated,
        })
    }

    /// Start a new episode from rest.
    pub fn reset(&mut self) {
        self.plant.reset();
        if let Some(p) = self.classical.as_mut() {
            p.reset();
        }
        self.ended_at = None;
    }
}
