//! What a worker needs to know beyond the plant: the controller it interleaves with, the observation
//! shape (n, m of eqs 95–97), the torque scale of an action, and the safety supervisor.

use concerto_control::{ControlError, ControllerKind, Pid, PidGains, SafetySupervisor};
use concerto_plant::{DEG, DT};
use serde::{Deserialize, Serialize};

/// The classical partner of the policy, or none (pure SAC, §4.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrainController {
    Pid,
    Pi,
    Pd,
    None,
}

impl TrainController {
    pub fn kind(self) -> Option<ControllerKind> {
        match self {
            TrainController::Pid => Some(ControllerKind::Pid),
            TrainController::Pi => Some(ControllerKind::Pi),
            TrainController::Pd => Some(ControllerKind::Pd),
            TrainController::None => None,
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            TrainController::Pid => "pid",
            TrainController::Pi => "pi",
            TrainController::Pd => "pd",
            TrainController::None => "none",
        }
    }
}

impl std::str::FromStr for TrainController {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "pid" => Ok(TrainController::Pid),
            "pi" => Ok(TrainController::Pi),
            "pd" => Ok(TrainController::Pd),
            "none" => Ok(TrainController::None),
            _ => Err(format!("`{s}` is not pid, pi, pd or none")),
        }
    }
}

/// Rollout settings; defaults from `shared/rl-prototype.md` (n = m = 3, T = 0.5 N·m).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RolloutConfig {
    /// Classical partner (`none` = the policy owns every slot, no interleaving).
    pub controller: TrainController,
    /// n of eq (95): future reference angles per wing in the observation.
    pub n_ref: usize,
    /// m of eq (95): past (angle, torque) pairs per wing.
    pub m_hist: usize,
    /// Torque of a unit action, N·m (actions are in [−1, 1]).
    pub torque_scale: f64,
    /// The observation's angle filter (`concerto_policy::ObsLayout::angle_filter_slots`): the
    /// measured angles enter the history through an exponential average of the tracking error
    /// with weight 1/N. Absent: raw angles, as eq 97 (docs/robustness.md).
    pub angle_filter_slots: Option<u32>,
    /// Safety supervisor: on a policy slot where some |E|, or its prediction
    /// |E + Ė·`supervisor_horizon_ms`|, exceeds this many degrees, the supervisor's PD brake
    /// (Table 2's P and D) replaces the policy's torque (and no transition is recorded for that
    /// slot; see `concerto_control::SafetySupervisor`). `None` disables it; it never acts without a classical controller.
    pub supervisor_deg: Option<f64>,
    /// Look-ahead of the supervisor's error prediction, ms.
    pub supervisor_horizon_ms: f64,
    /// Torque clamp on the classical controller's output, N·m.
    pub classical_clamp: Option<f64>,
    /// The classical partner's derivative filter (`concerto_control::Pid::with_derivative_filter`):
    /// its D term acts on an exponential average of de/dt with weight 1/N over its own updates
    /// (one per 1 ms). Absent: Table 2's PID as the paper runs it (docs/robustness.md).
    pub classical_derivative_filter: Option<u32>,
    /// Reward the policy on the bench's true angles (`concerto_plant::Plant::truth`) instead of the
    /// measured ones: privileged training information only a simulated bench has (a real bench's
    /// truth is its measurement, so there it changes nothing). The policy still sees only measured
    /// angles. Under sensor noise the measured reward E|e + n| is nearly flat in the true error e
    /// for |e| below the noise's σ; the true one is not (docs/robustness.md).
    pub reward_from_truth: bool,
}

impl Default for RolloutConfig {
    fn default() -> Self {
        RolloutConfig {
            controller: TrainController::Pid,
            n_ref: 3,
            m_hist: 3,
            torque_scale: 0.5,
            angle_filter_slots: None,
            supervisor_deg: Some(60.0),
            supervisor_horizon_ms: 2.0,
            classical_clamp: None,
            classical_derivative_filter: None,
            reward_from_truth: false,
        }
    }
}

impl RolloutConfig {
    pub fn layout(&self) -> concerto_policy::ObsLayout {
        concerto_policy::ObsLayout::new(self.n_ref, self.m_hist)
            .with_angle_filter(self.angle_filter_slots)
    }

    /// The classical partner of these settings, or none (`controller = none`). The one place
    /// that reads them: workers, evaluations and `ObservationSpec` use it.
    pub fn classical(&self) -> Option<ClassicalPartner> {
        let kind = self.controller.kind()?;
        Some(ClassicalPartner {
            gains: kind.default_gains(),
            period_s: 2.0 * DT,
            clamp_nm: self.classical_clamp,
            derivative_filter: self.classical_derivative_filter,
        })
    }

    /// The safety supervisor of these settings: `supervisor_deg` and the horizon with Table 2's
    /// P and D as the brake (docs/safety.md), or none — always none without a classical partner.
    /// The one place that reads the settings: workers, evaluations and `ObservationSpec` use it.
    pub fn supervisor(&self) -> Option<SafetySupervisor> {
        self.controller.kind()?;
        self.supervisor_deg.map(|d| SafetySupervisor {
            threshold_rad: d * DEG,
            horizon_s: self.supervisor_horizon_ms * 1e-3,
            ..SafetySupervisor::DEFAULT
        })
    }
}

/// The classical partner as it flies: Table 2's gains without the terms its kind lacks, updated
/// every second slot (1000 Hz), its output clamped or not, its D term filtered or not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClassicalPartner {
    pub gains: PidGains,
    /// Its own period, s (2 slots).
    pub period_s: f64,
    /// |u| ≤ this, N·m, on its output; `None`: no clamp.
    pub clamp_nm: Option<f64>,
    /// N of the derivative filter (`Pid::with_derivative_filter`); `None`: the plain PID.
    pub derivative_filter: Option<u32>,
}

impl ClassicalPartner {
    /// A fresh controller with these settings.
    pub fn pid(&self) -> Result<Pid, ControlError> {
        Pid::new(self.gains, self.period_s, self.clamp_nm)?
            .with_derivative_filter(self.derivative_filter)
    }
}
