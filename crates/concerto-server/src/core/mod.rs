//! One experiment on the learner: a thread owns its [`Session`] (the experiment core that
//! `concerto train` drives too), the policy store, the write-ahead log and the checkpoints; gRPC
//! handlers talk to it through a bounded command channel. This module is only that adapter (the
//! order of a step, its error policy and the run's figures are the session's): here the handle
//! the handlers hold, `open.rs` opening an experiment (new, or restored and its log replayed),
//! `thread.rs` the thread's loop, `effects.rs` what a step writes (log, store, version watch).
//!
//! With the learner pace (the default) the thread runs the updates owed after a batch before it
//! answers and takes the next one, so the update-to-data ratio holds whatever the workers do: a
//! full channel is backpressure on their streams. With `[learner] pace = "realtime"` it answers
//! a batch as soon as it is stored and runs the owed updates one at a time while no command
//! waits: ingestion never waits for training (docs/realtime.md). A panic inside the thread fails this experiment only: it is caught, the reason is
//! kept for every later call (FAILED_PRECONDITION), and the `concerto_experiments{state="failed"}`
//! gauge counts it.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::error::Result;
use concerto_experiment::{Ack, ResolvedRun, SessionError, SessionStatus, WorkerReport};
use concerto_proto::v1;
use concerto_sac::ActorSpec;
use concerto_store::PolicyStore;
use tokio::sync::{OwnedSemaphorePermit, mpsc, oneshot, watch};

use concerto_persist::Fsync;

use concerto_farm::{Holds, Identities};

mod effects;
mod open;
mod thread;

pub use open::{init, start};

pub type IngestReply = Result<v1::PushAck, SessionError>;

pub enum Cmd {
    /// A batch, with the decode-budget permit that covers its bytes until it is stored.
    Ingest(
        Box<v1::TransitionBatch>,
        Option<OwnedSemaphorePermit>,
        oneshot::Sender<IngestReply>,
    ),
    /// Wake the thread for a due checkpoint (the flag, not the message, is what makes it happen).
    Checkpoint,
    /// Once a second: `--fsync interval` forces what the log holds to the disk, and a status
    /// left partly refreshed by the last batches is refreshed whole.
    Tick,
    Shutdown(oneshot::Sender<Result<()>>),
}

/// The handle gRPC handlers hold.
pub struct Experiment {
    pub id: String,
    pub run: ResolvedRun,
    pub run_config_json: String,
    pub actor_spec_json: String,
    /// The actor's architecture (what `GetPolicy` in ONNX form is built from).
    pub actor_spec: ActorSpec,
    pub obs_dim: usize,
    pub tx: mpsc::Sender<Cmd>,
    /// Refreshed by the thread before it answers a batch, so an acknowledged batch is visible.
    pub snapshot: Arc<Mutex<SessionStatus>>,
    pub version: watch::Receiver<u64>,
    pub store: PolicyStore,
    /// Set by the periodic ticker; the thread checkpoints after its current command.
    pub checkpoint_due: Arc<AtomicBool>,
    /// Worker names and leases (concerto-farm's rules, `identity.rs`); taken briefly by the gRPC handlers.
    pub identities: Mutex<Identities>,
    /// The 1000 Hz PID's cost on this experiment's bench (Table 3's reference), computed once.
    pub pid_1000hz: Option<f64>,
    /// `worker --farm` processes sent here that may not have registered yet.
    pub(super) assigned: Mutex<Holds>,
    pub(super) failure: Arc<Mutex<Option<String>>>,
    /// Updates/s over the thread's last measuring window (f64 bits).
    pub(super) updates_per_second: Arc<AtomicU64>,
}

impl Experiment {
    /// Why the experiment stopped, if it did.
    pub fn failure(&self) -> Option<String> {
        self.failure
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    pub fn identities(&self) -> std::sync::MutexGuard<'_, Identities> {
        self.identities.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Workers holding a lease now, plus farm workers assigned here within the last
    /// [`concerto_farm::ASSIGNMENT_HOLD`] that may not have registered yet.
    pub fn workers_claimed(&self, now: Instant) -> usize {
        let live = {
            let ids = self.identities();
            self.status()
                .ledger
                .workers
                .keys()
                .filter(|&&w| ids.live(w, now))
                .count()
        };
        let held = self
            .assigned
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .count(now);
        live + held
    }

    /// Count a farm worker sent here (for [`Experiment::workers_claimed`]).
    pub fn reserve(&self, now: Instant) {
        self.assigned
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .reserve(now);
    }

    /// SAC updates per second over the last second or so of the experiment's thread.
    pub fn updates_per_second(&self) -> f64 {
        f64::from_bits(self.updates_per_second.load(Ordering::Relaxed))
    }

    /// The status as of the last acknowledged batch (its aggregate over the benches' reports
    /// computed now: the experiment thread keeps the reports, not their aggregate, current).
    pub fn status(&self) -> SessionStatus {
        let mut s = self
            .snapshot
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        s.aggregate = concerto_experiment::Aggregate::of(s.reports.values());
        s
    }
}

/// Learner-wide options of every experiment thread.
#[derive(Debug, Clone, Default)]
pub struct Options {
    pub wal: bool,
    /// When the write-ahead log is forced to the disk (`--fsync`).
    pub fsync: Fsync,
    /// Fault injection for the tests (`CONCERTO_FAULT_PANIC_EXPERIMENT`, read only by a binary
    /// built with `--features fault-injection`): the thread of this experiment panics on its
    /// first batch.
    pub panic_experiment: Option<String>,
    /// How long a worker's lease outlives its last unary push (concerto-farm's `Identities`).
    pub lease_ttl: std::time::Duration,
    /// Experiments this learner holds at most, failed and damaged ones included
    /// (`--max-experiments`).
    pub max_experiments: usize,
}

pub fn experiment_dir(data: &Path, id: &str) -> PathBuf {
    data.join("experiments").join(id)
}

/// What a batch says of its bench.
pub fn worker_report(b: &v1::TransitionBatch) -> WorkerReport {
    let p = b.progress.unwrap_or_default();
    WorkerReport {
        avg_reward: b.avg_reward.filter(|v| v.is_finite()),
        env_steps: b.env_steps,
        progress: concerto_policy::BenchProgress {
            best_avg_reward: p.best_avg_reward.filter(|v| v.is_finite()),
            steps_to_target: p.steps_to_target,
            first500_mean_abs_error_deg: p.first500_mean_abs_error_deg.filter(|v| v.is_finite()),
            last500_mean_abs_error_deg: p.last500_mean_abs_error_deg.filter(|v| v.is_finite()),
            damage_events: p.damage_events,
            terminations: p.terminations,
        },
        policy_version: b.policy_version,
    }
}

pub(super) fn push_ack(a: &Ack) -> v1::PushAck {
    v1::PushAck {
        worker_id: a.worker,
        sequence: a.sequence,
        accepted: a.accepted as u32,
        duplicate: a.duplicate,
        worker_accepted_transitions: a.worker_accepted,
        latest_version: a.latest_version,
        finished: a.finished,
    }
}
