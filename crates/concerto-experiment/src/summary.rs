//! summary.json: what a finished run reports, with the same keys whether it ran embedded
//! (`concerto train`) or on a learner. Average rewards are the paper's cost (eq 99; lower is better).

use serde::{Deserialize, Serialize};

use crate::WorkerReport;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Mean over benches of each bench's best 2000-step running average.
    pub best_avg_reward: Option<f64>,
    /// Mean over benches of each bench's latest running average.
    pub final_avg_reward: Option<f64>,
    /// The final deterministic policy scored from rest as the baselines are (steps 1000..4000).
    pub eval_avg_reward: Option<f64>,
    /// The first bench to pass the paper's PID+RL value, in that bench's env steps.
    pub steps_to_paper_target: Option<u64>,
    pub first500_mean_abs_error_deg: Option<f64>,
    pub last500_mean_abs_error_deg: Option<f64>,
    pub damage_events: u64,
    pub terminations: u64,
    /// Env steps summed over benches.
    pub env_steps: u64,
    /// Older runs have neither `updates` nor `updates_per_second`: they read as 0.
    #[serde(default)]
    pub updates: u64,
    pub wall_seconds: f64,
    #[serde(default)]
    pub updates_per_second: f64,
    pub seed: u64,
    pub condition: String,
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

/// What the reports of all benches say together (one bench: exactly its own figures).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Aggregate {
    pub best_avg_reward: Option<f64>,
    pub current_avg_reward: Option<f64>,
    pub steps_to_paper_target: Option<u64>,
    pub first500_mean_abs_error_deg: Option<f64>,
    pub last500_mean_abs_error_deg: Option<f64>,
    pub damage_events: u64,
    pub terminations: u64,
    pub env_steps: u64,
}

impl Aggregate {
    pub fn of<'a>(reports: impl IntoIterator<Item = &'a WorkerReport> + Clone) -> Aggregate {
        let r = || reports.clone().into_iter();
        Aggregate {
            best_avg_reward: mean(r().filter_map(|w| w.progress.best_avg_reward)),
            current_avg_reward: mean(r().filter_map(|w| w.avg_reward)),
            steps_to_paper_target: r().filter_map(|w| w.progress.steps_to_target).min(),
            first500_mean_abs_error_deg: mean(
                r().filter_map(|w| w.progress.first500_mean_abs_error_deg),
            ),
            last500_mean_abs_error_deg: mean(
                r().filter_map(|w| w.progress.last500_mean_abs_error_deg),
            ),
            damage_events: r().map(|w| w.progress.damage_events).sum(),
            terminations: r().map(|w| w.progress.terminations).sum(),
            env_steps: r().map(|w| w.env_steps).sum(),
        }
    }
}

impl Summary {
    pub fn new(
        a: &Aggregate,
        eval_avg_reward: Option<f64>,
        updates: u64,
        wall_seconds: f64,
        seed: u64,
        condition: &str,
    ) -> Summary {
        Summary {
            best_avg_reward: a.best_avg_reward,
            final_avg_reward: a.current_avg_reward,
            eval_avg_reward,
            steps_to_paper_target: a.steps_to_paper_target,
            first500_mean_abs_error_deg: a.first500_mean_abs_error_deg,
            last500_mean_abs_error_deg: a.last500_mean_abs_error_deg,
            damage_events: a.damage_events,
            terminations: a.terminations,
            env_steps: a.env_steps,
            updates,
            wall_seconds,
            updates_per_second: if wall_seconds > 0.0 {
                updates as f64 / wall_seconds
            } else {
                0.0
            },
            seed,
            condition: condition.to_string(),
        }
    }

    /// One plain sentence for a person at a terminal; `pid_1000hz` is the 1000 Hz PID's cost on
    /// the same bench ([`ResolvedRun::pid_1000hz_cost`](crate::ResolvedRun::pid_1000hz_cost)).
    pub fn sentence(&self, pid_1000hz: Option<f64>) -> String {
        let best = self
            .best_avg_reward
            .map_or("no full 2000-step window".to_string(), |b| {
                format!("best average cost {b:.4}")
            });
        let vs = match (self.best_avg_reward, pid_1000hz) {
            (Some(b), Some(p)) => crate::improvement_pct(b, p).map_or(String::new(), |pct| {
                format!(", {pct:.1} % below the 1000 Hz PID's {p:.4}")
            }),
            _ => String::new(),
        };
        format!(
            "{}: {best}{vs} after {} env steps and {} updates in {:.0} s ({} damage events).",
            self.condition, self.env_steps, self.updates, self.wall_seconds, self.damage_events
        )
    }
}
