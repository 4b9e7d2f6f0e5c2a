//! One experiment's series, resolved once when it opens so the ingest path does no label lookups.

use std::collections::BTreeMap;
use std::sync::Arc;

use prometheus::{Counter, Gauge, Histogram, IntCounter, IntGauge};

use super::Metrics;

impl Metrics {
    /// The handles of one experiment's series, created at zero.
    pub fn experiment(self: &Arc<Self>, id: &str) -> ExperimentMetrics {
        let l = [id];
        ExperimentMetrics {
            id: id.to_string(),
            all: self.clone(),
            transitions_accepted: self.transitions_accepted.with_label_values(&l),
            batches_rejected: self.batches_rejected.with_label_values(&l),
            batches_duplicate: self.batches_duplicate.with_label_values(&l),
            batches_abandoned: self.batches_abandoned.with_label_values(&l),
            sac_updates: self.sac_updates.with_label_values(&l),
            forgone_updates: self.forgone_updates.with_label_values(&l),
            achieved_ratio: self.achieved_ratio.with_label_values(&l),
            lag_transitions: self.lag_transitions.with_label_values(&l),
            checkpoint_failures: self.checkpoint_failures.with_label_values(&l),
            checkpoint_duration: self.checkpoint_duration.with_label_values(&l),
            policy_version: self.policy_version.with_label_values(&l),
            replay_size: self.replay_size.with_label_values(&l),
            env_steps: self.env_steps.with_label_values(&l),
            best_avg_reward: None,
            workers: BTreeMap::new(),
        }
    }
}

/// One worker's series. Its average cost appears with the first finite value it reports (a gauge
/// at 0 would read as a perfect cost).
struct WorkerMetrics {
    avg_reward: Option<Gauge>,
    env_steps: IntGauge,
    transitions_accepted: IntCounter,
}

/// One experiment's series, resolved once so the ingest path does no label lookups.
pub struct ExperimentMetrics {
    id: String,
    all: Arc<Metrics>,
    pub transitions_accepted: IntCounter,
    pub batches_rejected: IntCounter,
    pub batches_duplicate: IntCounter,
    pub batches_abandoned: IntCounter,
    pub sac_updates: IntCounter,
    forgone_updates: Counter,
    achieved_ratio: Gauge,
    lag_transitions: Gauge,
    pub checkpoint_failures: IntCounter,
    pub checkpoint_duration: Histogram,
    pub policy_version: IntGauge,
    pub replay_size: IntGauge,
    pub env_steps: IntGauge,
    /// Created with the first best value, for the same reason as a worker's average cost.
    best_avg_reward: Option<Gauge>,
    workers: BTreeMap<u32, WorkerMetrics>,
}

impl ExperimentMetrics {
    pub fn set_running(&self) {
        self.all.experiments.with_label_values(&["running"]).inc();
    }

    /// A running experiment stopped by an error or a panic.
    pub fn set_failed(&self) {
        self.all.experiments.with_label_values(&["running"]).dec();
        self.all.experiments.with_label_values(&["failed"]).inc();
    }

    /// A running experiment that reached its `max_env_steps`.
    pub fn set_finished(&self) {
        self.all.experiments.with_label_values(&["running"]).dec();
        self.all.experiments.with_label_values(&["finished"]).inc();
    }

    /// An accepted batch of `n` transitions from worker `w`, with what the worker reported.
    pub fn worker_batch(&mut self, w: u32, n: u64, avg_reward: Option<f64>, env_steps: u64) {
        let (id, all) = (&self.id, &self.all);
        let l = || [id.clone(), w.to_string()];
        let m = self.workers.entry(w).or_insert_with(|| WorkerMetrics {
            avg_reward: None,
            env_steps: all.worker_env_steps.with_label_values(&l()),
            transitions_accepted: all.worker_transitions_accepted.with_label_values(&l()),
        });
        m.transitions_accepted.inc_by(n);
        m.env_steps
            .set(i64::try_from(env_steps).unwrap_or(i64::MAX));
        if let Some(avg_reward) = avg_reward.filter(|v| v.is_finite()) {
            m.avg_reward
                .get_or_insert_with(|| all.avg_reward.with_label_values(&l()))
                .set(avg_reward);
        }
        self.transitions_accepted.inc_by(n);
    }

    /// The experiment's PID reference, if its bench has one (set once, at start).
    pub fn set_pid_1000hz_cost(&self, v: Option<f64>) {
        if let Some(v) = v.filter(|v| v.is_finite()) {
            self.all
                .pid_1000hz_cost
                .with_label_values(&[self.id.as_str()])
                .set(v);
        }
    }

    /// How well the learner keeps pace ([`concerto_learner::PaceStats`]).
    pub fn set_pace(&self, p: &concerto_learner::PaceStats) {
        self.achieved_ratio.set(p.achieved_updates_per_transition);
        self.lag_transitions.set(p.lag_transitions);
        let more = p.forgone_updates - self.forgone_updates.get();
        if more > 0.0 {
            self.forgone_updates.inc_by(more);
        }
    }

    pub fn set_best_avg_reward(&mut self, v: f64) {
        let (id, all) = (&self.id, &self.all);
        self.best_avg_reward
            .get_or_insert_with(|| all.best_avg_reward.with_label_values(&[id.as_str()]))
            .set(v);
    }
}
