//! Prometheus metrics of the learner (`experiment.rs`: one experiment's handles) and their HTTP
//! endpoint (`endpoint.rs`: `GET` anything → the exposition).
//!
//! Every series is labelled with its `experiment`; per-worker series add `worker` (the worker id).
//! An experiment's series are created at zero when the experiment opens, so a dashboard's `rate()`
//! has a series to show before the first rejected batch or checkpoint.

mod endpoint;
mod experiment;

use crate::error::Result;
use prometheus::{
    CounterVec, Encoder, GaugeVec, HistogramOpts, HistogramVec, IntCounterVec, IntGaugeVec, Opts,
    Registry, TextEncoder,
};

/// Checkpoint durations span a small replay (milliseconds) to a full 1M-transition ring (seconds).
const CHECKPOINT_BUCKETS: [f64; 12] = [
    0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0,
];

pub struct Metrics {
    pub registry: Registry,
    transitions_accepted: IntCounterVec,
    batches_rejected: IntCounterVec,
    batches_duplicate: IntCounterVec,
    batches_abandoned: IntCounterVec,
    sac_updates: IntCounterVec,
    forgone_updates: CounterVec,
    achieved_ratio: GaugeVec,
    lag_transitions: GaugeVec,
    checkpoint_failures: IntCounterVec,
    checkpoint_duration: HistogramVec,
    policy_version: IntGaugeVec,
    replay_size: IntGaugeVec,
    best_avg_reward: GaugeVec,
    pid_1000hz_cost: GaugeVec,
    env_steps: IntGaugeVec,
    avg_reward: GaugeVec,
    worker_env_steps: IntGaugeVec,
    worker_transitions_accepted: IntCounterVec,
    experiments: IntGaugeVec,
    /// The learner-wide bounds (`--max-experiments`, ...), by name.
    pub bounds: IntGaugeVec,
}

fn counter(r: &Registry, name: &str, help: &str, labels: &[&str]) -> Result<IntCounterVec> {
    let c = IntCounterVec::new(Opts::new(name, help), labels)?;
    r.register(Box::new(c.clone()))?;
    Ok(c)
}

fn float_counter(r: &Registry, name: &str, help: &str, labels: &[&str]) -> Result<CounterVec> {
    let c = CounterVec::new(Opts::new(name, help), labels)?;
    r.register(Box::new(c.clone()))?;
    Ok(c)
}

fn int_gauge(r: &Registry, name: &str, help: &str, labels: &[&str]) -> Result<IntGaugeVec> {
    let g = IntGaugeVec::new(Opts::new(name, help), labels)?;
    r.register(Box::new(g.clone()))?;
    Ok(g)
}

fn gauge(r: &Registry, name: &str, help: &str, labels: &[&str]) -> Result<GaugeVec> {
    let g = GaugeVec::new(Opts::new(name, help), labels)?;
    r.register(Box::new(g.clone()))?;
    Ok(g)
}

const E: &[&str] = &["experiment"];
const EW: &[&str] = &["experiment", "worker"];

impl Metrics {
    pub fn new() -> Result<Self> {
        let r = Registry::new();
        let checkpoint_duration = HistogramVec::new(
            HistogramOpts::new(
                "concerto_checkpoint_duration_seconds",
                "Time to write one checkpoint (rotate the log, serialise, fsync, rename, flush the store).",
            )
            .buckets(CHECKPOINT_BUCKETS.to_vec()),
            E,
        )?;
        r.register(Box::new(checkpoint_duration.clone()))?;
        Ok(Metrics {
            transitions_accepted: counter(
                &r,
                "concerto_transitions_accepted_total",
                "Transitions accepted into replay (resends counted once; includes batches re-ingested from the write-ahead log at restore).",
                E,
            )?,
            batches_rejected: counter(
                &r,
                "concerto_batches_rejected_total",
                "Transition batches rejected as malformed (nothing of them stored).",
                E,
            )?,
            batches_duplicate: counter(
                &r,
                "concerto_batches_duplicate_total",
                "Resent batches acknowledged again as duplicates (nothing stored twice).",
                E,
            )?,
            batches_abandoned: counter(
                &r,
                "concerto_batches_abandoned_total",
                "Batches not stored because their sender had stopped waiting (its deadline passed, or it cancelled) before the experiment thread took them.",
                E,
            )?,
            sac_updates: counter(
                &r,
                "concerto_sac_updates_total",
                "SAC gradient updates done.",
                E,
            )?,
            forgone_updates: float_counter(
                &r,
                "concerto_sac_forgone_updates_total",
                "Updates owed by the update-to-data ratio and forgiven because a realtime-paced learner fell more than max_lag_transitions behind.",
                E,
            )?,
            achieved_ratio: gauge(
                &r,
                "concerto_achieved_updates_per_transition",
                "Updates attempted per transition that earned update credit (the configured updates_per_transition when the learner keeps pace, less when it does not).",
                E,
            )?,
            lag_transitions: gauge(
                &r,
                "concerto_learner_lag_transitions",
                "Transitions stored and not yet trained on, in the update-to-data ratio's terms (owed updates / updates_per_transition).",
                E,
            )?,
            checkpoint_failures: counter(
                &r,
                "concerto_checkpoint_failures_total",
                "Checkpoints that failed to be written.",
                E,
            )?,
            checkpoint_duration,
            policy_version: int_gauge(
                &r,
                "concerto_policy_version",
                "Latest published policy version.",
                E,
            )?,
            replay_size: int_gauge(
                &r,
                "concerto_replay_size",
                "Transitions held in the replay buffer.",
                E,
            )?,
            best_avg_reward: gauge(
                &r,
                "concerto_best_avg_reward",
                "Best (lowest) mean over workers of their running average cost, taken once every worker has reported.",
                E,
            )?,
            pid_1000hz_cost: gauge(
                &r,
                "concerto_pid_1000hz_cost",
                "The 1000 Hz PID's cost on the experiment's bench (Table 3's reference: improvement = 1 - best / this).",
                E,
            )?,
            env_steps: int_gauge(
                &r,
                "concerto_env_steps",
                "Env steps of the experiment: the sum of its workers' latest reports (what max_env_steps counts).",
                E,
            )?,
            avg_reward: gauge(
                &r,
                "concerto_avg_reward",
                "Running average cost (eq 99, lower is better) a worker reported with its latest batch.",
                EW,
            )?,
            worker_env_steps: int_gauge(
                &r,
                "concerto_worker_env_steps",
                "Env steps (0.5 ms slots) a worker's bench had run at its latest batch (restarts at 0 with the worker).",
                EW,
            )?,
            worker_transitions_accepted: counter(
                &r,
                "concerto_worker_transitions_accepted_total",
                "Transitions of one worker accepted into replay.",
                EW,
            )?,
            experiments: int_gauge(
                &r,
                "concerto_experiments",
                "Experiments on this learner by state: running, failed (could not be restored, or stopped by an error) or damaged (one of its files is not what was written); calls to a failed or damaged one answer FAILED_PRECONDITION.",
                &["state"],
            )?,
            bounds: int_gauge(
                &r,
                "concerto_learner_bound",
                "The learner-wide bounds a client is refused (RESOURCE_EXHAUSTED) beyond, by flag: max_experiments.",
                &["bound"],
            )?,
            registry: r,
        })
    }

    /// An experiment that could not be restored: `damaged` (one of its files is not what was
    /// written) or `failed`.
    pub fn experiment_failed_to_open(&self, damaged: bool) {
        let state = if damaged { "damaged" } else { "failed" };
        self.experiments.with_label_values(&[state]).inc();
    }

    pub fn render(&self) -> Vec<u8> {
        let mut out = Vec::new();
        let _ = TextEncoder::new().encode(&self.registry.gather(), &mut out);
        out
    }
}

pub use endpoint::{serve, serve_registry};
pub use experiment::ExperimentMetrics;
