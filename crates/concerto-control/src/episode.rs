//! Episode bookkeeping shared by every mode: the paper's average reward (eq 99 over a window of steps,
//! plant-spec §6: the mean of r over steps 1000..N), mean |E| per wing, terminations.

use concerto_plant::{DEG, PerWing};
use serde::Serialize;

use crate::StepOutcome;

/// First step of the averaging window of Table 3 / plant-spec §6 (0.5 s).
pub const TABLE3_WINDOW_START: u64 = 1000;

/// Accumulates step outcomes from `window_start` on.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeStats {
    window_start: u64,
    sum_cost: f64,
    sum_true_cost: f64,
    sum_abs_error: PerWing,
    count: u64,
    steps: u64,
    terminated_at: Option<u64>,
    peak_abs_error: f64,
}

/// The finished numbers, as `simulate --json` prints them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeSummary {
    /// Mean of r = ¼Σ|E_i| (rad) over the window: the paper's "average reward" (a cost).
    pub avg_reward: Option<f64>,
    /// The same mean on the bench's true angles (`StepOutcome::true_cost`): equal to `avg_reward`
    /// on a bench without sensor noise; on a noisy one, what the wings did rather than what the
    /// sensors saw (`avg_reward` also holds the noise itself, about 0.8 σ per wing).
    pub avg_true_cost: Option<f64>,
    /// Mean |E_i| per wing over the window, degrees.
    pub mean_abs_error_deg: Option<PerWing>,
    /// [first, last] step index of the window.
    pub window: [u64; 2],
    pub steps: u64,
    pub terminated: bool,
    pub terminated_at: Option<u64>,
    /// Largest |E_i| over every step of the episode (not only the window), degrees: how close the
    /// bench came to the 90° damage limit.
    pub peak_abs_error_deg: f64,
}

impl EpisodeStats {
    pub fn new(window_start: u64) -> Self {
        EpisodeStats {
            window_start,
            sum_cost: 0.0,
            sum_true_cost: 0.0,
            sum_abs_error: [0.0; 4],
            count: 0,
            steps: 0,
            terminated_at: None,
            peak_abs_error: 0.0,
        }
    }

    /// The Table 3 window for an episode of `steps` steps: 1000..N, or the whole run if it is shorter.
    pub fn table3(steps: u64) -> Self {
        Self::new(if steps > TABLE3_WINDOW_START {
            TABLE3_WINDOW_START
        } else {
            0
        })
    }

    pub fn record(&mut self, o: &StepOutcome) {
        self.steps = o.step + 1;
        self.peak_abs_error = o
            .errors
            .iter()
            .fold(self.peak_abs_error, |m, e| m.max(e.abs()));
        if o.terminated && self.terminated_at.is_none() {
            self.terminated_at = Some(o.step + 1);
        }
        if o.step >= self.window_start {
            self.count += 1;
            self.sum_cost += o.cost;
            self.sum_true_cost += o.true_cost;
            for i in 0..4 {
                self.sum_abs_error[i] += o.errors[i].abs();
            }
        }
    }

    pub fn summary(&self) -> EpisodeSummary {
        let n = self.count as f64;
        EpisodeSummary {
            avg_reward: (self.count > 0).then(|| self.sum_cost / n),
            avg_true_cost: (self.count > 0).then(|| self.sum_true_cost / n),
            mean_abs_error_deg: (self.count > 0).then(|| self.sum_abs_error.map(|s| s / n / DEG)),
            window: [self.window_start, self.steps.saturating_sub(1)],
            steps: self.steps,
            terminated: self.terminated_at.is_some(),
            terminated_at: self.terminated_at,
            peak_abs_error_deg: self.peak_abs_error / DEG,
        }
    }
}
