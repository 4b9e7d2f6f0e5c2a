//! What `concerto worker` reports of itself: the status file (`--status-file`) and its Prometheus
//! endpoint (`--metrics`), both from one [`WorkerStatusFile`], refreshed by one task.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use concerto_client::{HandOverDrops, UploadStatus};
use prometheus::{Encoder, Gauge, IntCounter, IntGauge, Opts, Registry, TextEncoder};
use serde::Serialize;

/// What the bench thread counts (shared with the reporting task).
#[derive(Debug, Default)]
pub struct BenchCounters {
    pub env_steps: std::sync::atomic::AtomicU64,
    /// Slots whose work ended after their deadline (`--realtime` only).
    pub missed_deadlines: std::sync::atomic::AtomicU64,
    /// The bench thread runs with real-time priority (`--realtime`, where the OS allows it).
    pub realtime_priority: std::sync::atomic::AtomicBool,
    /// Wall time the bench loop has run, microseconds.
    pub wall_micros: std::sync::atomic::AtomicU64,
    pub drops: Arc<HandOverDrops>,
}

#[derive(Debug, Default, Clone, Serialize)]
pub struct WorkerStatusFile {
    pub worker_id: u32,
    /// The name registered (absent for a fixed worker id).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worker_name: Option<String>,
    pub experiment: String,
    /// `learner` (the bench waits when the learner is behind) or `realtime` (wall-clock slots;
    /// the hand-over never waits, the surplus is dropped oldest-first).
    pub pace: String,
    /// Slots whose work ended after their 0.5 ms deadline (`realtime` only; 0 otherwise).
    pub missed_deadlines: u64,
    /// The bench thread got real-time priority (SCHED_FIFO); without it, busy cores can delay
    /// its wake-ups past a slot.
    pub realtime_priority: bool,
    /// Wall time of the bench loop so far (with `realtime`, slots × 0.5 ms when it keeps up).
    pub bench_wall_seconds: f64,
    /// The upload's counters, with the bench's own hand-over drops added to
    /// `handed_over_transitions` and `dropped_transitions`: handed over = acknowledged (this
    /// run) + pending + dropped + rejected + unwanted.
    #[serde(flatten)]
    pub upload: UploadStatus,
    pub finished: bool,
}

impl WorkerStatusFile {
    /// Fold the upload's latest status and the bench's counters in.
    pub fn update(&mut self, upload: &UploadStatus, bench: &BenchCounters) {
        let dropped = bench.drops.transitions.load(Ordering::Relaxed);
        self.upload = upload.clone();
        self.upload.handed_over_transitions += dropped;
        self.upload.dropped_transitions += dropped;
        self.upload.dropped_batches += bench.drops.batches.load(Ordering::Relaxed);
        self.upload.env_steps = self
            .upload
            .env_steps
            .max(bench.env_steps.load(Ordering::Relaxed));
        self.missed_deadlines = bench.missed_deadlines.load(Ordering::Relaxed);
        self.realtime_priority = bench.realtime_priority.load(Ordering::Relaxed);
        self.bench_wall_seconds = bench.wall_micros.load(Ordering::Relaxed) as f64 * 1e-6;
    }

    /// Write the status file, whole or not at all (a failure is logged: the bench goes on).
    pub fn write(&self, path: &Option<PathBuf>) {
        let Some(p) = path else { return };
        if let Err(e) = concerto_persist::json::write(p, self) {
            tracing::warn!("status file: {e}");
        }
    }

    /// The Prometheus exposition of this status (labelled with experiment and worker id).
    pub fn render(&self) -> Vec<u8> {
        let r = Registry::new();
        let labels = [
            ("experiment".to_string(), self.experiment.clone()),
            ("worker".to_string(), self.worker_id.to_string()),
        ];
        let opts = |name: &str, help: &str| {
            Opts::new(name, help).const_labels(labels.iter().cloned().collect())
        };
        let u = &self.upload;
        let counters = [
            (
                "concerto_worker_missed_deadlines_total",
                "Slots whose work ended after their 0.5 ms deadline (--realtime).",
                self.missed_deadlines,
            ),
            (
                "concerto_worker_handed_over_transitions_total",
                "Transitions the bench handed over for upload.",
                u.handed_over_transitions,
            ),
            (
                "concerto_worker_dropped_transitions_total",
                "Transitions dropped because the learner was behind and the upload buffer full (never sent).",
                u.dropped_transitions,
            ),
            (
                "concerto_worker_acked_transitions_total",
                "Transitions of this process the learner acknowledged.",
                u.acked_transitions_this_run,
            ),
        ];
        for (name, help, v) in counters {
            if let Ok(c) = IntCounter::with_opts(opts(name, help)) {
                c.inc_by(v);
                let _ = r.register(Box::new(c));
            }
        }
        if let Ok(g) = Gauge::with_opts(opts(
            "concerto_worker_buffer_fill_ratio",
            "Unacknowledged batches held / --buffer-batches.",
        )) {
            g.set(u.buffer_fill);
            let _ = r.register(Box::new(g));
        }
        if let Ok(g) = IntGauge::with_opts(opts(
            "concerto_worker_bench_env_steps",
            "Env steps (0.5 ms slots) this worker's bench has run.",
        )) {
            g.set(i64::try_from(u.env_steps).unwrap_or(i64::MAX));
            let _ = r.register(Box::new(g));
        }
        let mut out = Vec::new();
        let _ = TextEncoder::new().encode(&r.gather(), &mut out);
        out
    }
}

/// The status shared by the reporting task, the metrics endpoint and the end of the run.
pub type SharedStatus = Arc<Mutex<WorkerStatusFile>>;

/// Refresh the status (file and metrics) when woken and every 250 ms, until `stop`.
pub async fn report_status(
    status: SharedStatus,
    mut upload: tokio::sync::watch::Receiver<UploadStatus>,
    bench: Arc<BenchCounters>,
    path: Option<PathBuf>,
    stop: Arc<AtomicBool>,
) {
    while !stop.load(Ordering::Relaxed) {
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_millis(250)) => {}
            r = upload.changed() => if r.is_err() { break },
        }
        let snapshot = {
            let mut st = status.lock().unwrap_or_else(|e| e.into_inner());
            st.update(&upload.borrow_and_update(), &bench);
            st.clone()
        };
        snapshot.write(&path);
    }
}
