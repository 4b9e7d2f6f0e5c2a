//! Run metrics from per-step slot reports: the running average of eq (99) over a 2000-step window,
//! its best value, the first and last 500 steps' tracking error, and terminations.

use std::collections::VecDeque;

use concerto_plant::{DAMAGE_LIMIT_RAD, DEG};
use concerto_rollout::SlotReport;

/// Window of the running average reward (eq 99), env steps.
pub const AVG_WINDOW: usize = 2000;
/// Steps of the first/last tracking-error figures (§4.3 looks at the first 500 steps).
pub const EDGE_STEPS: usize = 500;

#[derive(Debug, Clone)]
pub struct RunMetrics {
    window: VecDeque<f64>,
    window_sum: f64,
    pub env_steps: u64,
    pub best_avg: Option<f64>,
    pub steps_to_target: Option<u64>,
    target: Option<f64>,
    first500_sum: f64,
    first500_n: u64,
    last500: VecDeque<f64>,
    pub terminations: u64,
    pub damage_events: u64,
    row_abs_error: [f64; 4],
    row_n: u64,
}

impl RunMetrics {
    /// `target` is the paper's PID+RL value for the condition (for `steps_to_paper_target`).
    pub fn new(target: Option<f64>) -> Self {
        RunMetrics {
            window: VecDeque::with_capacity(AVG_WINDOW),
            window_sum: 0.0,
            env_steps: 0,
            best_avg: None,
            steps_to_target: None,
            target,
            first500_sum: 0.0,
            first500_n: 0,
            last500: VecDeque::with_capacity(EDGE_STEPS),
            terminations: 0,
            damage_events: 0,
            row_abs_error: [0.0; 4],
            row_n: 0,
        }
    }

    pub fn record(&mut self, r: &SlotReport) {
        self.env_steps += 1;
        if self.window.len() == AVG_WINDOW {
            self.window_sum -= self.window.pop_front().unwrap_or(0.0);
        }
        self.window.push_back(r.cost);
        self.window_sum += r.cost;
        if self.window.len() == AVG_WINDOW {
            let avg = self.avg().unwrap_or(f64::INFINITY);
            if self.best_avg.is_none_or(|b| avg < b) {
                self.best_avg = Some(avg);
            }
            if self.steps_to_target.is_none() && self.target.is_some_and(|t| avg < t) {
                self.steps_to_target = Some(self.env_steps);
            }
        }
        let mean_abs_deg = r.errors.iter().map(|e| e.abs()).sum::<f64>() / 4.0 / DEG;
        if self.first500_n < EDGE_STEPS as u64 {
            self.first500_sum += mean_abs_deg;
            self.first500_n += 1;
        }
        if self.last500.len() == EDGE_STEPS {
            self.last500.pop_front();
        }
        self.last500.push_back(mean_abs_deg);
        for i in 0..4 {
            self.row_abs_error[i] += r.errors[i].abs();
        }
        self.row_n += 1;
        if r.terminated {
            self.terminations += 1;
        }
        if r.errors.iter().any(|e| e.abs() > DAMAGE_LIMIT_RAD) {
            self.damage_events += 1;
        }
    }

    /// The running average over the last 2000 steps (fewer at the start).
    pub fn avg(&self) -> Option<f64> {
        (!self.window.is_empty()).then(|| self.window_sum / self.window.len() as f64)
    }

    pub fn first500(&self) -> Option<f64> {
        (self.first500_n > 0).then(|| self.first500_sum / self.first500_n as f64)
    }

    pub fn last500(&self) -> Option<f64> {
        (!self.last500.is_empty())
            .then(|| self.last500.iter().sum::<f64>() / self.last500.len() as f64)
    }

    /// Mean |E| per wing (degrees) since the last call; resets the accumulator.
    pub fn take_row_errors(&mut self) -> [f64; 4] {
        let n = self.row_n.max(1) as f64;
        let out = self.row_abs_error.map(|s| s / n / DEG);
        self.row_abs_error = [0.0; 4];
        self.row_n = 0;
        out
    }
}
