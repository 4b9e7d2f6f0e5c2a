//! Cutting a host's stream of transitions into upload batches. A batch holds at most `size`
//! transitions, all chosen by one policy version (the protocol's `policy_version` is per batch),
//! and carries the host's run metrics as they were when it was cut.

use crate::{BenchProgress, PolicyError, RunMetrics, Transition};

/// One batch from the control loop: transitions all chosen by one policy version, with the
/// host's metrics at the cut.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub transitions: Vec<Transition>,
    /// The version that chose every action of the batch.
    pub policy_version: u64,
    /// The host's running average cost (eq 99, lower is better); `None` before its first step.
    pub avg_reward: Option<f64>,
    /// The host's env steps so far.
    pub env_steps: u64,
    /// The rest of the host's run metrics.
    pub progress: BenchProgress,
}

/// Takes transitions one at a time; cuts a [`Batch`] when `size` are held or when the policy
/// version changes (the held ones go out before the first transition of the new version).
#[derive(Debug, Clone)]
pub struct Batcher {
    size: usize,
    held: Vec<Transition>,
}

impl Batcher {
    /// A batcher cutting at `size` transitions (at least 1).
    pub fn new(size: usize) -> Result<Self, PolicyError> {
        if size == 0 {
            return Err(PolicyError::Config("batch size must be >= 1".into()));
        }
        Ok(Self {
            size,
            held: Vec::with_capacity(size),
        })
    }

    /// Transitions held for the next batch.
    pub fn len(&self) -> usize {
        self.held.len()
    }

    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }

    /// Adds `t`; returns the batch this cut, if any, with `metrics` attached. At most one batch
    /// is cut per call: a version change cuts the held transitions and starts a new batch with
    /// `t` (which, with `size` ≥ 2, cannot be full yet); with `size` = 1 nothing is held between
    /// calls.
    pub fn push(&mut self, t: Transition, metrics: &RunMetrics) -> Option<Batch> {
        let version_changed = self
            .held
            .first()
            .is_some_and(|h| h.policy_version != t.policy_version);
        let cut = if version_changed {
            self.cut(metrics)
        } else {
            None
        };
        self.held.push(t);
        if cut.is_none() && self.held.len() >= self.size {
            return self.cut(metrics);
        }
        cut
    }

    /// The held transitions as a final batch (`None` if there are none): at the end of a run.
    pub fn flush(&mut self, metrics: &RunMetrics) -> Option<Batch> {
        self.cut(metrics)
    }

    fn cut(&mut self, m: &RunMetrics) -> Option<Batch> {
        let policy_version = self.held.first()?.policy_version;
        let transitions = std::mem::replace(&mut self.held, Vec::with_capacity(self.size));
        Some(Batch {
            transitions,
            policy_version,
            avg_reward: m.avg(),
            env_steps: m.env_steps,
            progress: m.progress(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(version: u64, reward: f32) -> Transition {
        Transition {
            obs: vec![0.0; 2],
            action: vec![0.0; 4],
            reward,
            next_obs: vec![0.0; 2],
            done: false,
            policy_version: version,
        }
    }

    fn rewards(b: &Batch) -> Vec<f32> {
        b.transitions.iter().map(|t| t.reward).collect()
    }

    #[test]
    fn cuts_by_size() {
        let m = RunMetrics::new(None);
        let mut b = Batcher::new(3).unwrap();
        assert!(b.push(t(1, 0.0), &m).is_none());
        assert!(b.push(t(1, 1.0), &m).is_none());
        let out = b
            .push(t(1, 2.0), &m)
            .expect("third transition fills the batch");
        assert_eq!(rewards(&out), vec![0.0, 1.0, 2.0]);
        assert_eq!(out.policy_version, 1);
        assert!(b.is_empty());
        assert!(b.push(t(1, 3.0), &m).is_none());
        assert_eq!(b.len(), 1);
        // Size 1: every transition is its own batch.
        let mut one = Batcher::new(1).unwrap();
        assert_eq!(rewards(&one.push(t(1, 5.0), &m).unwrap()), vec![5.0]);
        assert_eq!(rewards(&one.push(t(2, 6.0), &m).unwrap()), vec![6.0]);
        assert!(matches!(Batcher::new(0), Err(PolicyError::Config(_))));
    }

    #[test]
    fn cuts_by_version_change() {
        let m = RunMetrics::new(None);
        let mut b = Batcher::new(4).unwrap();
        assert!(b.push(t(1, 0.0), &m).is_none());
        assert!(b.push(t(1, 1.0), &m).is_none());
        let out = b
            .push(t(2, 2.0), &m)
            .expect("a new version cuts the old one's batch");
        assert_eq!((out.policy_version, rewards(&out)), (1, vec![0.0, 1.0]));
        assert_eq!(
            b.len(),
            1,
            "the new version's transition starts the next batch"
        );
        // Size 2: the version cut and the new transition do not fill a second batch at once.
        let mut two = Batcher::new(2).unwrap();
        assert!(two.push(t(1, 0.0), &m).is_none());
        let out = two.push(t(3, 1.0), &m).unwrap();
        assert_eq!((out.policy_version, rewards(&out)), (1, vec![0.0]));
        let out = two.push(t(3, 2.0), &m).unwrap();
        assert_eq!((out.policy_version, rewards(&out)), (3, vec![1.0, 2.0]));
    }

    #[test]
    fn final_flush() {
        let m = RunMetrics::new(None);
        let mut b = Batcher::new(10).unwrap();
        assert!(b.flush(&m).is_none(), "nothing held, no batch");
        b.push(t(7, 0.5), &m);
        b.push(t(7, 0.25), &m);
        let out = b.flush(&m).unwrap();
        assert_eq!((out.policy_version, rewards(&out)), (7, vec![0.5, 0.25]));
        assert!(b.flush(&m).is_none());
    }

    #[test]
    fn metrics_are_attached_at_the_cut() {
        let mut m = RunMetrics::new(Some(0.1));
        let mut b = Batcher::new(2).unwrap();
        let none = b.push(t(1, 0.0), &m).map(|x| x.avg_reward);
        assert_eq!(none, None, "not cut yet");
        let out = b.push(t(1, 0.0), &m).unwrap();
        assert_eq!(out.avg_reward, None, "no step recorded yet");
        assert_eq!(out.env_steps, 0);
        assert_eq!(out.progress, BenchProgress::default());
        m.record(0.5, &[0.0, 0.0, 0.0, 2.0], true);
        m.record(0.25, &[0.0; 4], false);
        b.push(t(1, 0.0), &m);
        let out = b.push(t(1, 0.0), &m).unwrap();
        assert_eq!(out.avg_reward, Some(0.375));
        assert_eq!(out.env_steps, 2);
        assert_eq!(out.progress, m.progress());
        assert_eq!(
            (out.progress.terminations, out.progress.damage_events),
            (1, 1)
        );
        assert!(out.progress.first500_mean_abs_error_deg.is_some());
        // A later step changes what the next batch carries, not what was cut.
        m.record(1.0, &[0.0; 4], false);
        b.push(t(1, 0.0), &m);
        assert_eq!(b.flush(&m).unwrap().env_steps, 3);
        assert_eq!(out.env_steps, 2);
    }
}
