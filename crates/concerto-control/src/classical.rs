//! Building the classical-only loops of the baselines: "1000 Hz" and "2000 Hz" PID/PI/PD.

use concerto_plant::{
    BenchRealism, Condition, DT, PlantParams, RealisticBench, Reference, TandemWingPlant,
};

use crate::{ClosedLoop, ControlError, ControllerKind, Pid, Schedule};

/// The rate of a classical-only loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClassicalRate {
    /// Updates on even slots (1 ms period), zero torque on odd slots (the empty RL slot).
    Hz1000,
    /// Updates every slot (0.5 ms period).
    Hz2000,
}

impl ClassicalRate {
    pub fn from_hz(hz: u32) -> Result<Self, ControlError> {
        match hz {
            1000 => Ok(ClassicalRate::Hz1000),
            2000 => Ok(ClassicalRate::Hz2000),
            other => Err(ControlError::Invalid {
                field: "rate",
                reason: format!("{other} Hz is not 1000 or 2000"),
            }),
        }
    }

    pub fn hz(self) -> u32 {
        match self {
            ClassicalRate::Hz1000 => 1000,
            ClassicalRate::Hz2000 => 2000,
        }
    }

    pub fn schedule(self) -> Schedule {
        match self {
            ClassicalRate::Hz1000 => Schedule::Classical1000,
            ClassicalRate::Hz2000 => Schedule::Classical2000,
        }
    }
}

/// The simulated bench (with optional realism) behind a loop.
pub type SimBench = RealisticBench<TandemWingPlant>;

/// A simulated bench under a classical controller alone, with Table 2's gains for `kind` and, if
/// asked, a low-pass on its derivative term (`Pid::with_derivative_filter`, over its own updates).
pub fn classical_loop(
    params: &PlantParams,
    realism: &BenchRealism,
    condition: &Condition,
    kind: ControllerKind,
    rate: ClassicalRate,
    derivative_filter: Option<u32>,
) -> Result<ClosedLoop<SimBench>, ControlError> {
    let params = realism.perturb_params(params)?;
    let plant = RealisticBench::new(TandemWingPlant::new(&params, condition)?, realism.clone())?;
    let schedule = rate.schedule();
    let dt_c = DT * schedule.classical_period_steps() as f64;
    let pid =
        Pid::new(kind.default_gains(), dt_c, None)?.with_derivative_filter(derivative_filter)?;
    ClosedLoop::new(plant, Reference::new(condition), schedule, Some(pid), None)
}
