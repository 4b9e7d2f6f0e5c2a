//! What a bench host in any language needs besides the policy: how to build the observation of
//! eqs 95–97, how to scale an action to torque, and the safety supervisor's rule (docs/bench-host.md).
//! The learner sends it in `RegisterResponse.observation`; it is derived here, from the same
//! settings the simulated workers use, so a foreign host and a Rust worker cannot disagree.

use concerto_control::SafetySupervisor;
use concerto_plant::{DT, PerWing};
use concerto_policy::ObsLayout;
use concerto_rollout::{ClassicalPartner, TrainController};

use crate::ResolvedRun;

/// The host's side of an experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct HostContract {
    /// n, m and the number of wings of eq 95 (the flat order is `ObsLayout`'s).
    pub layout: ObsLayout,
    /// The reference of eq 1: φ_ref,i(t) = A_i sin(2π f t + ϕ_i).
    pub frequency_hz: f64,
    pub amplitudes_rad: PerWing,
    pub phases_rad: PerWing,
    /// One control slot, s.
    pub dt_s: f64,
    /// N·m of a unit action; observed torques are divided by it.
    pub torque_scale: f64,
    pub controller: TrainController,
    /// The classical partner: its gains (Table 2's, without D for `pi`, without I for `pd`), its
    /// period, its output clamp and its derivative filter; `None` without one.
    pub classical: Option<ClassicalPartner>,
    /// The supervisor every policy slot passes (none without a classical partner).
    pub supervisor: Option<SafetySupervisor>,
    /// The supervisor's threshold as configured, degrees (`supervisor.threshold_rad` is it in
    /// radians, the unit of the comparison).
    pub supervisor_deg: Option<f64>,
}

impl ResolvedRun {
    /// The contract of this experiment's benches.
    pub fn host_contract(&self) -> HostContract {
        let r = &self.config.rollout;
        HostContract {
            layout: r.layout(),
            frequency_hz: self.condition.frequency_hz,
            amplitudes_rad: self.condition.amplitudes_rad(),
            phases_rad: self.condition.phases_rad,
            dt_s: DT,
            torque_scale: r.torque_scale,
            controller: r.controller,
            classical: r.classical(),
            supervisor: r.supervisor(),
            supervisor_deg: r.supervisor().and(r.supervisor_deg),
        }
    }
}
