//! `R_deque` and the composition schedule: a helper for the learner (pure, no clock).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::ComposerConfig;

/// A bounded window of the most recent per-step costs (`R_deque` of Algorithm 2) that also counts
/// samples since the last composition. Time is the sample counter.
///
/// A composition is due when the window is full and at least `period` samples arrived since the
/// previous one; so the first call happens after `max(window, period)` samples and the composer never
/// sees a partly filled window. Non-finite costs are stored as given (then `compose` refuses the
/// window until they scroll out).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RewardWindow {
    capacity: usize,
    period: usize,
    samples: VecDeque<f64>,
    since_compose: usize,
}

impl RewardWindow {
    /// A window of `capacity` samples, due every `period` samples (both at least 1).
    pub fn new(capacity: usize, period: usize) -> Self {
        let capacity = capacity.max(1);
        Self {
            capacity,
            period: period.max(1),
            samples: VecDeque::with_capacity(capacity),
            since_compose: 0,
        }
    }

    /// A window with the config's `window` and `period`.
    pub fn from_config(config: &ComposerConfig) -> Self {
        Self::new(config.window, config.period)
    }

    /// Appends one cost sample, dropping the oldest beyond capacity.
    pub fn push(&mut self, cost: f64) {
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back(cost);
        self.since_compose = self.since_compose.saturating_add(1);
    }

    /// Whether the learner should call [`crate::Composer::compose`] now.
    pub fn is_due(&self) -> bool {
        self.samples.len() == self.capacity && self.since_compose >= self.period
    }

    /// Restarts the period count; call after a composition (successful or not).
    pub fn mark_composed(&mut self) {
        self.since_compose = 0;
    }

    /// The samples, oldest first, as one slice.
    pub fn as_slice(&mut self) -> &[f64] {
        self.samples.make_contiguous()
    }

    /// Number of samples held.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether no sample is held.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn due_when_full_and_period_elapsed() {
        let mut w = RewardWindow::new(3, 2);
        w.push(1.0);
        w.push(2.0);
        assert!(!w.is_due(), "not full yet");
        w.push(3.0);
        assert!(w.is_due());
        assert_eq!(w.as_slice(), &[1.0, 2.0, 3.0]);
        w.mark_composed();
        w.push(4.0);
        assert!(!w.is_due());
        w.push(5.0);
        assert!(w.is_due());
        assert_eq!(w.as_slice(), &[3.0, 4.0, 5.0]);
        assert_eq!(w.len(), 3);
    }

    #[test]
    fn default_config_gives_non_overlapping_windows() {
        let mut w = RewardWindow::from_config(&ComposerConfig::default());
        let mut calls = 0;
        for i in 0..5000 {
            w.push(i as f64);
            if w.is_due() {
                calls += 1;
                assert_eq!(w.as_slice()[0], (i + 1 - 1000) as f64);
                w.mark_composed();
            }
        }
        assert_eq!(calls, 5);
    }
}
