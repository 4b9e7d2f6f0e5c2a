//! One bench under one schedule: the loop that samples the error at the start of each 0.5 ms step,
//! lets the slot owner act, advances the plant and scores the step (eq 98, λ = ¼).

use concerto_plant::{DAMAGE_LIMIT_RAD, DT, Measurement, PerWing, Plant, Reference};

use crate::{ControlError, Pid, Schedule, SlotOwner};

/// Keeps the policy away from the damage limit: on a policy slot where some tracking error already
/// exceeds `threshold_rad`, the classical controller's last command is applied instead of the policy's.
/// This goes beyond the paper (which relies on interleaving alone).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetySupervisor {
    pub threshold_rad: f64,
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Index of the step just taken (the torque acted over [k·dt, (k+1)·dt]).
    pub step: u64,
    /// Who owned the slot (after any supervisor override).
    pub owner: SlotOwner,
    /// Whether the supervisor replaced the policy's torque.
    pub overridden: bool,
    /// Torque that acted, N·m.
    pub torque: PerWing,
    /// Tracking errors E_i = φ_ref,i − φ_i after the step, rad.
    pub errors: PerWing,
    /// r = ¼ Σ|E_i| after the step (eq 98 with λ = ¼; the paper's cost, lower is better).
    pub cost: f64,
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
    last_classical: PerWing,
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
            last_classical: [0.0; 4],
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
        if owner == SlotOwner::Policy
            && let Some(s) = self.supervisor
            && self.classical.is_some()
            && e.iter().any(|v| v.abs() > s.threshold_rad)
        {
            overridden = true;
        }
        let torque = match owner {
            SlotOwner::Classical => {
                let pid = self.classical.as_mut().ok_or(ControlError::Invalid {
                    field: "controller",
                    reason: "missing".into(),
                })?;
                self.last_classical = pid.update(e);
                self.last_classical
            }
            SlotOwner::Policy if overridden => {
                owner = SlotOwner::Classical;
                self.last_classical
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
            terminated,
        })
    }

    /// Start a new episode from rest.
    pub fn reset(&mut self) {
        self.plant.reset();
        if let Some(p) = self.classical.as_mut() {
            p.reset();
        }
        self.last_classical = [0.0; 4];
        self.ended_at = None;
    }
}
