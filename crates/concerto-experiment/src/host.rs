//! What a bench host in any language needs besides the policy: how to build the observation of
//! eqs 95–97, how to scale an action to torque, and the safety supervisor's rule (docs/bench-host.md).
//! The learner sends it in `RegisterResponse.observation`; it is derived here, from the same
//! settings the simulated workers use, so a foreign host and a Rust worker cannot disagree.

use concerto_control::SafetySupervisor;
use concerto_plant::{DT, PerWing};
use concerto_policy::ObsLayout;
use concerto_rollout::TrainController;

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
    /// N of the classical partner's derivative filter (its D term acts on an exponential average
    /// of de/dt with weight 1/N over its 1 kHz updates); `None`: Table 2's plain PID.
    pub classical_derivative_filter: Option<u32>,
    /// The supervisor every policy slot passes (none without a classical partner).
    pub supervisor: Option<SafetySupervisor>,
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
            classical_derivative_filter: r.classical_derivative_filter,
            supervisor: r.supervisor(),
        }
    }
}
