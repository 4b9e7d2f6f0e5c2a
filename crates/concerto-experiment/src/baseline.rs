//! The classical controller alone on a run's bench, scored as Tables 3 and 4 score it: 4000 steps
//! from rest, the mean cost over steps 1000..4000. What "improvement over the 1000 Hz PID" is
//! measured against.

use concerto_control::{
    ClassicalRate, ControlError, ControllerKind, EpisodeStats, EpisodeSummary, classical_loop,
};
use concerto_plant::{BenchRealism, Condition, PlantParams};

use crate::ResolvedRun;

/// One classical-only episode of `steps` steps (stops at a termination); `derivative_filter` as
/// [`classical_loop`]'s (`None`: the paper's controller).
pub fn classical_episode(
    condition: &Condition,
    params: &PlantParams,
    realism: &BenchRealism,
    kind: ControllerKind,
    rate: ClassicalRate,
    derivative_filter: Option<u32>,
    steps: u64,
) -> Result<EpisodeSummary, ControlError> {
    let mut cl = classical_loop(params, realism, condition, kind, rate, derivative_filter)?;
    let mut stats = EpisodeStats::table3(steps);
    for _ in 0..steps {
        let out = cl.step([0.0; 4])?;
        stats.record(&out);
        if out.terminated {
            break;
        }
    }
    Ok(stats.summary())
}

impl ResolvedRun {
    /// The 1000 Hz PID's cost on this run's bench (Table 3's first row, in this simulator).
    pub fn pid_1000hz_cost(&self) -> Option<f64> {
        classical_episode(
            &self.condition,
            &self.params,
            &self.realism,
            ControllerKind::Pid,
            ClassicalRate::Hz1000,
            None,
            4000,
        )
        .ok()
        .and_then(|s| s.avg_reward)
    }
}
