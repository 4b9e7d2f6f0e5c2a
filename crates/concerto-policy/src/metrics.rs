//! Run metrics from per-step scores: the running average of eq (99) over a 2000-step window, its
//! best value, the first and last 500 steps' tracking error, terminations and damage events. The
//! embedded `concerto train`, the gRPC worker and a real bench host score a run with this one type.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

/// Window of the running average reward (eq 99), env steps.
pub const AVG_WINDOW: usize = 2000;
/// Steps of the first/last tracking-error figures (§4.3 looks at the first 500 steps).
pub const EDGE_STEPS: usize = 500;
/// One degree in radians. Equal to `concerto_plant::DEG` (this crate does not depend on the
/// plant; concerto-rollout's tests check the two agree).
pub const DEG: f64 = std::f64::consts::PI / 180.0;
/// |E| beyond which a step counts as a damage event: 90°, the termination threshold of §3.5.
/// Equal to `concerto_plant::DAMAGE_LIMIT_RAD` (checked in concerto-rollout's tests).
pub const DAMAGE_LIMIT_RAD: f64 = std::f64::consts::FRAC_PI_2;

/// A bench host's run so far, as a learner shows it per worker (a snapshot of [`RunMetrics`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct BenchProgress {
    /// Lowest full-window (2000-step) running average cost of eq (99); `None` before the first
    /// full window.
    pub best_avg_reward: Option<f64>,
    /// Env steps until the running average first beat the paper's PID+RL value.
    pub steps_to_target: Option<u64>,
    /// Mean |E| over the wings and the first 500 steps, degrees.
    pub first500_mean_abs_error_deg: Option<f64>,
    /// Mean |E| over the wings and the last 500 steps, degrees.
    pub last500_mean_abs_error_deg: Option<f64>,
    /// Steps with some |E| beyond 90°.
    pub damage_events: u64,
    /// Episodes ended by termination (§3.5).
    pub terminations: u64,
}

/// A run's score, step by step ([`RunMetrics::record`]): eq (99)'s running average `mean(r)`
/// over the last [`AVG_WINDOW`] steps and its best full-window value, the steps until it beat
/// the target, the first / last [`EDGE_STEPS`] steps' mean |E|, terminations, damage events and
/// the per-wing error of the current metrics row.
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

    /// One env step: its cost r = ¼Σ|E_i| (rad, eq 98 with λ = ¼), the tracking errors E_i (rad)
    /// after it, and whether it terminated the episode.
    pub fn record(&mut self, cost: f64, errors: &[f64; 4], terminated: bool) {
        self.env_steps += 1;
        if self.window.len() == AVG_WINDOW {
            self.window_sum -= self.window.pop_front().unwrap_or(0.0);
        }
        self.window.push_back(cost);
        self.window_sum += cost;
        if self.window.len() == AVG_WINDOW {
            let avg = self.avg().unwrap_or(f64::INFINITY);
            if self.best_avg.is_none_or(|b| avg < b) {
                self.best_avg = Some(avg);
            }
            if self.steps_to_target.is_none() && self.target.is_some_and(|t| avg < t) {
                self.steps_to_target = Some(self.env_steps);
            }
        }
        let mean_abs_deg = errors.iter().map(|e| e.abs()).sum::<f64>() / 4.0 / DEG;
        if self.first500_n < EDGE_STEPS as u64 {
            self.first500_sum += mean_abs_deg;
            self.first500_n += 1;
        }
        if self.last500.len() == EDGE_STEPS {
            self.last500.pop_front();
        }
        self.last500.push_back(mean_abs_deg);
        for (sum, e) in self.row_abs_error.iter_mut().zip(errors) {
            *sum += e.abs();
        }
        self.row_n += 1;
        if terminated {
            self.terminations += 1;
        }
        if errors.iter().any(|e| e.abs() > DAMAGE_LIMIT_RAD) {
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

    /// The run so far, as a batch carries it to the learner.
    pub fn progress(&self) -> BenchProgress {
        BenchProgress {
            best_avg_reward: self.best_avg,
            steps_to_target: self.steps_to_target,
            first500_mean_abs_error_deg: self.first500(),
            last500_mean_abs_error_deg: self.last500(),
            damage_events: self.damage_events,
            terminations: self.terminations,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn running_average_best_and_target() {
        let mut m = RunMetrics::new(Some(0.5));
        assert_eq!((m.avg(), m.first500(), m.last500()), (None, None, None));
        for _ in 0..AVG_WINDOW {
            m.record(1.0, &[0.0; 4], false);
        }
        assert_eq!(m.avg(), Some(1.0));
        assert_eq!(m.best_avg, Some(1.0));
        assert_eq!(m.steps_to_target, None);
        // Replacing the whole window by cost 0.25 brings the average under the target of 0.5
        // when more than two thirds of the window has been replaced.
        for _ in 0..AVG_WINDOW {
            m.record(0.25, &[0.0; 4], false);
        }
        assert_eq!(m.avg(), Some(0.25));
        assert_eq!(m.best_avg, Some(0.25));
        let first_below = (AVG_WINDOW as f64 * 2.0 / 3.0).floor() as u64 + 1;
        assert_eq!(m.steps_to_target, Some(AVG_WINDOW as u64 + first_below));
        // A worse window does not lower the best.
        for _ in 0..AVG_WINDOW {
            m.record(2.0, &[0.0; 4], false);
        }
        assert_eq!(m.best_avg, Some(0.25));
        assert_eq!(m.env_steps, 3 * AVG_WINDOW as u64);
    }

    #[test]
    fn errors_terminations_and_damage() {
        let mut m = RunMetrics::new(None);
        let ten = 10.0 * DEG;
        for _ in 0..EDGE_STEPS {
            m.record(ten, &[ten; 4], false);
        }
        for k in 0..EDGE_STEPS {
            let big = k == 0;
            let e = if big {
                [100.0 * DEG, 0.0, 0.0, 0.0]
            } else {
                [-2.0 * DEG; 4]
            };
            m.record(0.0, &e, big);
        }
        assert!((m.first500().unwrap() - 10.0).abs() < 1e-9);
        let last = (25.0 + 2.0 * (EDGE_STEPS as f64 - 1.0)) / EDGE_STEPS as f64;
        assert!((m.last500().unwrap() - last).abs() < 1e-9);
        assert_eq!((m.terminations, m.damage_events), (1, 1));
        let rows = m.take_row_errors();
        let n = 2.0 * EDGE_STEPS as f64;
        assert!((rows[0] - (10.0 * 500.0 + 100.0 + 2.0 * 499.0) / n).abs() < 1e-9);
        assert!((rows[3] - (10.0 * 500.0 + 2.0 * 499.0) / n).abs() < 1e-9);
        assert_eq!(m.take_row_errors(), [0.0; 4], "the row accumulator resets");
        let p = m.progress();
        assert_eq!(p.damage_events, 1);
        assert_eq!(p.terminations, 1);
        assert_eq!(p.first500_mean_abs_error_deg, m.first500());
        assert_eq!(p.last500_mean_abs_error_deg, m.last500());
        assert_eq!(p.best_avg_reward, None, "no full window yet");
    }
}
