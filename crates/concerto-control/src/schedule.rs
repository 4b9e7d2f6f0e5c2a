//! The time-interleaved schedule of Algorithm 1: who owns each 0.5 ms control slot.
//!
//! Algorithm 1 gives even slots to the agent and odd slots to the PID. We give the classical controller
//! the even slots instead (slot 0 included), so that with an empty RL slot the schedule is exactly the
//! "1000 Hz PID" baseline of plant-spec §6 and a zero policy reproduces it bit for bit. The two are the
//! same mechanism shifted by one slot.

use serde::{Deserialize, Serialize};

/// Who acts during one environment step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SlotOwner {
    /// The classical controller updates and applies its output.
    Classical,
    /// The RL policy's torque is applied.
    Policy,
    /// Nobody: zero torque (the empty RL slot of the 1000 Hz baselines).
    Empty,
}

/// A slot schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// "1000 Hz PID": classical on even slots, zero torque on odd slots.
    Classical1000,
    /// "2000 Hz PID": classical on every slot.
    Classical2000,
    /// "1000 Hz PID+RL": classical on even slots, policy on odd slots (Algorithm 1).
    Interleaved,
    /// Pure SAC without interleaving (§4.2): the policy owns every slot.
    PolicyOnly,
}

impl Schedule {
    pub fn owner(self, step: u64) -> SlotOwner {
        let even = step.is_multiple_of(2);
        match self {
            Schedule::Classical1000 if even => SlotOwner::Classical,
            Schedule::Classical1000 => SlotOwner::Empty,
            Schedule::Classical2000 => SlotOwner::Classical,
            Schedule::Interleaved if even => SlotOwner::Classical,
            Schedule::Interleaved => SlotOwner::Policy,
            Schedule::PolicyOnly => SlotOwner::Policy,
        }
    }

    /// The classical controller's own period in units of environment steps.
    pub fn classical_period_steps(self) -> u32 {
        match self {
            Schedule::Classical2000 => 1,
            _ => 2,
        }
    }

    /// Whether a classical controller takes part.
    pub fn uses_classical(self) -> bool {
        !matches!(self, Schedule::PolicyOnly)
    }

    /// Whether a policy takes part.
    pub fn uses_policy(self) -> bool {
        matches!(self, Schedule::Interleaved | Schedule::PolicyOnly)
    }

    /// Number of environment steps between two consecutive policy slots (one RL transition spans this).
    pub fn policy_stride(self) -> u64 {
        match self {
            Schedule::PolicyOnly => 1,
            _ => 2,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slots_alternate_as_algorithm_1() {
        let owners: Vec<_> = (0..4).map(|k| Schedule::Interleaved.owner(k)).collect();
        assert_eq!(
            owners,
            [
                SlotOwner::Classical,
                SlotOwner::Policy,
                SlotOwner::Classical,
                SlotOwner::Policy
            ]
        );
        assert_eq!(Schedule::Classical1000.owner(1), SlotOwner::Empty);
        assert_eq!(Schedule::Classical2000.owner(1), SlotOwner::Classical);
        assert!((0..10).all(|k| Schedule::PolicyOnly.owner(k) == SlotOwner::Policy));
    }
}
