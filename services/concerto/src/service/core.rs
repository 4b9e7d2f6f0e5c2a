//! One experiment on the learner: a thread owns its [`Session`] (the experiment core that
//! `concerto train` drives too), the policy store, the write-ahead log and the checkpoints; gRPC
//! handlers talk to it through a bounded command channel. This file is only that adapter: the
//! order of a step, its error policy and the run's figures are the session's.
//!
//! With the learner pace (the default) the thread runs the updates owed after a batch before it
//! answers and takes the next one, so the update-to-data ratio holds whatever the workers do: a
//! full channel is backpressure on their streams. With `[learner] pace = "realtime"` it answers
//! a batch as soon as it is stored and runs the owed updates one at a time while no command
//! waits: ingestion never waits for training (docs/realtime.md). A panic inside the thread fails this experiment only: it is caught, the reason is
//! kept for every later call (FAILED_PRECONDITION), and the `concerto_experiments{state="failed"}`
//! gauge counts it.

use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result};
use concerto_experiment::{
    Ack, BatchIn, Effects, ResolvedRun, Session, SessionBook, SessionError, SessionStatus,
    WorkerReport,
};
use concerto_learner::Publication;
use concerto_proto::v1;
use concerto_sac::ActorSpec;
use concerto_store::PolicyStore;
use prost::Message;
use tokio::sync::{OwnedSemaphorePermit, mpsc, oneshot, watch};

use concerto_persist::checkpoint::{Checkpointer, Header};
use concerto_persist::wal::{self, Wal};
use concerto_persist::{Damage, Fsync, PersistError, json};

use super::identity::Identities;
use super::metrics::{ExperimentMetrics, Metrics};
use crate::warm::WarmActor;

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
    /// Worker names and leases (`identity.rs`); taken briefly by the gRPC handlers.
    pub identities: Mutex<Identities>,
    /// The 1000 Hz PID's cost on this experiment's bench (Table 3's reference), computed once.
    pub pid_1000hz: Option<f64>,
    /// When `worker --farm` processes were sent here and may not have registered yet.
    assigned: Mutex<Vec<Instant>>,
    failure: Arc<Mutex<Option<String>>>,
    /// Updates/s over the thread's last measuring window (f64 bits).
    updates_per_second: Arc<AtomicU64>,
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
    /// [`ASSIGNMENT_HOLD`] that may not have registered yet.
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
        let mut a = self.assigned.lock().unwrap_or_else(|e| e.into_inner());
        a.retain(|t| now.saturating_duration_since(*t) < ASSIGNMENT_HOLD);
        live + a.len()
    }

    /// Count a farm worker sent here (for [`Experiment::workers_claimed`]).
    pub fn reserve(&self, now: Instant) {
        let mut a = self.assigned.lock().unwrap_or_else(|e| e.into_inner());
        // Bounded: a client asking in a loop cannot grow it beyond what one hold period allows.
        if a.len() < 4096 {
            a.push(now);
        }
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

/// How long an assignment to a farm worker counts before it registers (a worker registers within
/// a second of being assigned; its lease counts from then).
pub const ASSIGNMENT_HOLD: std::time::Duration = std::time::Duration::from_secs(5);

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
    /// How long a worker's lease outlives its last unary push (`identity.rs`).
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

fn push_ack(a: &Ack) -> v1::PushAck {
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

/// The service's side of a step: the write-ahead log before storing, the policy store and the
/// version watch on publication.
struct ServiceEffects<'a> {
    batch: &'a v1::TransitionBatch,
    wal: Option<(&'a mut Wal, &'a mut Vec<u8>)>,
    store: &'a PolicyStore,
    version_tx: &'a watch::Sender<u64>,
    metrics: &'a ExperimentMetrics,
    id: &'a str,
}

impl Effects for ServiceEffects<'_> {
    fn persist(&mut self, _b: &BatchIn<'_>) -> Result<(), String> {
        let Some((wal, buf)) = self.wal.as_mut() else {
            return Ok(());
        };
        // One reused buffer: a fresh ~300 B-per-transition Vec per batch costs page faults.
        buf.clear();
        self.batch
            .encode(*buf)
            .map_err(|e| format!("encoding the batch for the write-ahead log: {e}"))?;
        wal.append(buf)
            .map_err(|e| format!("write-ahead log: {e:#}; resend"))
    }

    fn publish(&mut self, p: &Publication) -> Result<(), String> {
        publish(self.store, self.version_tx, self.metrics, self.id, p).map_err(|e| format!("{e:#}"))
    }
}

/// The side effects of work without a batch (the publish loop after restore or after the
/// realtime pace's updates): the policy store and the version watch.
struct PublishFx<'a> {
    store: &'a PolicyStore,
    version_tx: &'a watch::Sender<u64>,
    metrics: &'a ExperimentMetrics,
    id: &'a str,
}

impl Effects for PublishFx<'_> {
    fn publish(&mut self, p: &Publication) -> Result<(), String> {
        publish(self.store, self.version_tx, self.metrics, self.id, p).map_err(|e| format!("{e:#}"))
    }
}

/// What the thread does next.
enum Work {
    Cmd(Cmd),
    /// Realtime pace, nothing waiting: one owed update.
    Train,
}

/// How often the realtime pace refreshes the status snapshot while it trains between batches.
const REFRESH_EVERY: std::time::Duration = std::time::Duration::from_millis(100);

/// Updates/s over windows of at least this long (`GetExperiment`'s `updates_per_second`).
const RATE_WINDOW: std::time::Duration = std::time::Duration::from_secs(1);

fn publish(
    store: &PolicyStore,
    version_tx: &watch::Sender<u64>,
    metrics: &ExperimentMetrics,
    id: &str,
    p: &Publication,
) -> Result<()> {
    let latest = store.latest()?.unwrap_or(0);
    if p.lineage.version > latest {
        store.put(p.lineage.version, &p.lineage, &p.weights)?;
        tracing::info!(experiment = %id, version = p.lineage.version, branch = %p.lineage.branch, "published");
    }
    metrics.policy_version.set(p.lineage.version as i64);
    version_tx.send_replace(p.lineage.version);
    Ok(())
}

struct Core {
    id: String,
    session: Session,
    store: PolicyStore,
    wal: Wal,
    wal_buf: Vec<u8>,
    metrics: ExperimentMetrics,
    snapshot: Arc<Mutex<SessionStatus>>,
    version_tx: watch::Sender<u64>,
    checkpoint_due: Arc<AtomicBool>,
    panic_on_batch: bool,
    ckpt: Checkpointer,
    dir: PathBuf,
    /// The final summary of a finished experiment is on disk.
    final_written: bool,
    /// `[learner] pace = "realtime"`.
    realtime: bool,
    last_refresh: Instant,
    /// Metrics and rates lag the snapshot (batches came within [`REFRESH_EVERY`] of a refresh).
    stale: bool,
    /// (start of the current window, updates then) of the updates/s estimate.
    rate_from: (Instant, u64),
    /// Updates/s over the last window, as f64 bits (read by `GetExperiment`).
    updates_per_second: Arc<AtomicU64>,
}

impl Core {
    /// One batch through the session; `replaying` = re-ingesting the write-ahead log at restore.
    fn ingest(&mut self, b: &v1::TransitionBatch, replaying: bool) -> IngestReply {
        if self.panic_on_batch && !replaying {
            panic!(
                "fault injection: CONCERTO_FAULT_PANIC_EXPERIMENT={}",
                self.id
            );
        }
        let report = worker_report(b);
        let flat = concerto_proto::as_flat(b);
        let batch = BatchIn {
            worker: b.worker_id,
            sequence: b.sequence,
            policy_version: b.policy_version,
            from_log: replaying,
            flat,
            report: &report,
        };
        let before = self.session.learner().sac().num_updates();
        let mut fx = ServiceEffects {
            batch: b,
            wal: (!replaying).then_some((&mut self.wal, &mut self.wal_buf)),
            store: &self.store,
            version_tx: &self.version_tx,
            metrics: &self.metrics,
            id: &self.id,
        };
        let r = self.session.step(&batch, &mut fx);
        let m = &mut self.metrics;
        m.sac_updates
            .inc_by(self.session.learner().sac().num_updates() - before);
        match &r {
            Ok(a) if a.duplicate => m.batches_duplicate.inc(),
            // After the end: nothing stored, nothing to count.
            Ok(a) if a.finished && a.accepted == 0 => {}
            Ok(a) => m.worker_batch(
                b.worker_id,
                a.accepted as u64,
                report.avg_reward,
                b.env_steps,
            ),
            Err(SessionError::Rejected { .. }) => m.batches_rejected.inc(),
            Err(_) => {}
        }
        r.map(|a| push_ack(&a))
    }

    /// Realtime pace: one owed update and the publish loop, between batches.
    fn train_between(&mut self) {
        let mut fx = PublishFx {
            store: &self.store,
            version_tx: &self.version_tx,
            metrics: &self.metrics,
            id: &self.id,
        };
        let before = self.session.learner().sac().num_updates();
        // A failure is the session's (`run` sees it); a skipped update is not counted as done.
        let _ = self.session.train_some(1, &mut fx);
        self.metrics
            .sac_updates
            .inc_by(self.session.learner().sac().num_updates() - before);
        if self.last_refresh.elapsed() >= REFRESH_EVERY {
            self.refresh();
        }
    }

    /// After a batch of `worker`: that worker's entries and the counters in the snapshot (the
    /// same cost whatever the number of workers), and a whole [`Core::refresh`] (metrics,
    /// rates) at most every [`REFRESH_EVERY`].
    fn refresh_after(&mut self, worker: u32) {
        if self.last_refresh.elapsed() >= REFRESH_EVERY {
            self.refresh();
            return;
        }
        let mut snap = self.snapshot.lock().unwrap_or_else(|e| e.into_inner());
        self.session.update_status(&mut snap, worker);
        self.stale = true;
    }

    fn refresh(&mut self) {
        self.last_refresh = Instant::now();
        self.stale = false;
        let (from, then) = self.rate_from;
        let updates = self.session.learner().sac().num_updates();
        let dt = from.elapsed();
        if dt >= RATE_WINDOW {
            let rate = updates.saturating_sub(then) as f64 / dt.as_secs_f64();
            self.updates_per_second
                .store(rate.to_bits(), Ordering::Relaxed);
            self.rate_from = (Instant::now(), updates);
        }
        let s = self.session.status();
        self.metrics.set_pace(&s.pace);
        if let Some(b) = s.aggregate.best_avg_reward {
            self.metrics.set_best_avg_reward(b);
        }
        self.metrics.replay_size.set(s.replay_size as i64);
        self.metrics
            .env_steps
            .set(i64::try_from(s.env_steps).unwrap_or(i64::MAX));
        *self.snapshot.lock().unwrap_or_else(|e| e.into_inner()) = s;
    }

    /// Write a checkpoint if anything changed since the last one (the checkpointer compares).
    fn checkpoint(&mut self) -> Result<()> {
        let _span = tracing::info_span!("checkpoint", experiment = %self.id).entered();
        let t = Instant::now();
        let l = self.session.learner();
        // A state the restore would refuse is never written: the last good checkpoint stays.
        anyhow::ensure!(
            l.sac().is_finite(),
            "the learner's weights are no longer finite (training diverged); not checkpointed"
        );
        let ck = l.checkpoint();
        let book = self.session.book();
        let mut header = Header::new(ck.counters.clone(), book.ledger, 0, book.reports);
        if self.ckpt.is_current(&ck, &header) {
            self.store.flush()?;
            return Ok(());
        }
        header.wal_from = self.wal.rotate()?;
        let wal_from = header.wal_from;
        let w = self.ckpt.write(&ck, l.replay(), header)?;
        self.store.flush()?;
        self.wal.prune(wal_from)?;
        self.metrics
            .checkpoint_duration
            .observe(t.elapsed().as_secs_f64());
        tracing::info!(experiment = %self.id, updates = l.sac().num_updates(), rows = w.rows, bytes = w.bytes, secs = t.elapsed().as_secs_f64(), "checkpoint written");
        Ok(())
    }

    /// The experiment reached its `max_env_steps`: write its final `summary.json` (the keys of
    /// `concerto train`'s, with the deterministic evaluation), `config.json` (the resolved
    /// configuration, as `concerto train` writes it: `concerto report` reads both), `lineage.json`
    /// (every published version's lineage) and a checkpoint.
    fn finish(&mut self) -> Result<()> {
        let _span = tracing::info_span!("finish", experiment = %self.id).entered();
        // Wall time from the experiment's creation (experiment.json is written then).
        let wall = std::fs::metadata(self.dir.join("experiment.json"))
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .map_or(0.0, |d| d.as_secs_f64());
        let summary = self.session.summary(wall)?;
        json::write(&self.dir.join("config.json"), &self.session.run().config)?;
        json::write(&self.dir.join("summary.json"), &summary)?;
        let lineage: Vec<serde_json::Value> = self.store.list()?;
        json::write(&self.dir.join("lineage.json"), &lineage)?;
        self.checkpoint()?;
        self.final_written = true;
        self.metrics.set_finished();
        tracing::info!(experiment = %self.id, env_steps = self.session.env_steps(), best = ?summary.best_avg_reward, "experiment finished");
        Ok(())
    }

    fn finish_logged(&mut self) {
        if let Err(e) = self.finish() {
            tracing::error!(experiment = %self.id, "writing the final summary failed: {e:#}");
        }
    }

    fn checkpoint_logged(&mut self) {
        if let Err(e) = self.checkpoint() {
            self.metrics.checkpoint_failures.inc();
            tracing::error!(experiment = %self.id, "checkpoint failed: {e:#}");
        }
    }

    /// Handle one command; `false` ends the thread.
    fn handle(&mut self, cmd: Cmd) -> bool {
        match cmd {
            Cmd::Ingest(_, permit, reply) if reply.is_closed() => {
                // Its sender stopped waiting (deadline, cancel, the handler's own timeout):
                // storing it now would acknowledge to no one a batch the sender will resend or
                // count as failed.
                drop(permit);
                self.metrics.batches_abandoned.inc();
            }
            Cmd::Ingest(b, permit, reply) => {
                let r = self.ingest(&b, false);
                drop(permit);
                if self.session.finished() && !self.final_written {
                    // Before the answer that says "finished": a worker that stops on it finds
                    // the experiment's summary written.
                    self.finish_logged();
                }
                self.refresh_after(b.worker_id);
                let _ = reply.send(r);
            }
            Cmd::Checkpoint => {}
            Cmd::Tick => {
                if let Err(e) = self.wal.sync_pending() {
                    tracing::error!(experiment = %self.id, "write-ahead log fsync failed: {e}");
                }
                if self.stale {
                    self.refresh();
                }
            }
            Cmd::Shutdown(reply) => {
                let r = self.checkpoint();
                let _ = reply.send(r);
                return false;
            }
        }
        if self.checkpoint_due.swap(false, Ordering::AcqRel) {
            self.checkpoint_logged();
        }
        true
    }

    /// The next command, or (realtime pace, nothing waiting, updates owed) an update; `None`
    /// when every handle is gone.
    fn next(&self, rx: &mut mpsc::Receiver<Cmd>) -> Option<Work> {
        if self.realtime && !self.session.finished() && self.session.updates_due() {
            match rx.try_recv() {
                Ok(cmd) => Some(Work::Cmd(cmd)),
                Err(mpsc::error::TryRecvError::Empty) => Some(Work::Train),
                Err(mpsc::error::TryRecvError::Disconnected) => None,
            }
        } else {
            rx.blocking_recv().map(Work::Cmd)
        }
    }

    fn work(&mut self, w: Work) -> bool {
        match w {
            Work::Cmd(cmd) => self.handle(cmd),
            Work::Train => {
                self.train_between();
                if self.checkpoint_due.swap(false, Ordering::AcqRel) {
                    self.checkpoint_logged();
                }
                true
            }
        }
    }

    fn run(mut self, mut rx: mpsc::Receiver<Cmd>, failure: Arc<Mutex<Option<String>>>) {
        while let Some(w) = self.next(&mut rx) {
            match std::panic::catch_unwind(AssertUnwindSafe(|| self.work(w))) {
                Ok(true) => {}
                Ok(false) => return,
                Err(p) => {
                    let what = p
                        .downcast_ref::<String>()
                        .cloned()
                        .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                        .unwrap_or_else(|| "unknown payload".into());
                    let reason = format!("the experiment thread panicked: {what}");
                    tracing::error!(experiment = %self.id, "{reason}");
                    *failure.lock().unwrap_or_else(|e| e.into_inner()) = Some(reason);
                    self.metrics.set_failed();
                    return;
                }
            }
            if let Some(f) = self.session.failure() {
                // Every later call is answered from `failure`; the thread has nothing left to do.
                *failure.lock().unwrap_or_else(|e| e.into_inner()) = Some(f.to_string());
                self.metrics.set_failed();
                return;
            }
        }
    }
}

/// Write a new experiment's files into `dir` (absent or empty): its spec, its worker names, its
/// policy store with version 1 and its first checkpoint; nothing stays open. The registry does
/// this in a directory it then renames into place, so an experiment is absent or complete.
pub fn init(
    id: &str,
    run: ResolvedRun,
    dir: &Path,
    warm: Option<&WarmActor>,
    opts: &Options,
    metrics: Arc<Metrics>,
) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    json::write(&dir.join("experiment.json"), &run.spec)?;
    Identities::create(dir)?;
    let opened = open(id, run, dir, Fresh::New(warm), opts, metrics)?;
    opened.core.store.flush()?;
    Ok(())
}

/// An experiment opened on disk, its thread not started yet.
struct Opened {
    core: Core,
    exp: Arc<Experiment>,
    rx: mpsc::Receiver<Cmd>,
    failure: Arc<Mutex<Option<String>>>,
}

/// Open the experiment this learner ran before in `dir` (its checkpoint must exist) and start its
/// thread. Every error is this experiment's: the caller marks it failed (or damaged, if a
/// [`Damage`] is among the causes) and serves the others.
pub fn start(
    id: &str,
    run: ResolvedRun,
    dir: &Path,
    opts: &Options,
    metrics: Arc<Metrics>,
) -> Result<Arc<Experiment>> {
    let Opened {
        mut core,
        exp,
        rx,
        failure,
    } = open(id, run, dir, Fresh::Restore, opts, metrics)?;
    core.metrics.set_running();
    if core.session.finished() {
        if core.final_written {
            core.metrics.set_finished();
        } else {
            core.finish()?;
        }
    }
    std::thread::Builder::new()
        .name(format!("learner-{id}"))
        .spawn(move || core.run(rx, failure))?;
    Ok(exp)
}

/// What [`open`] opens: a new experiment (built from its spec, its actor the warm start's if it
/// has one, and checkpointed) or one with a checkpoint, whose write-ahead log is then replayed.
enum Fresh<'a> {
    New(Option<&'a WarmActor>),
    Restore,
}

/// Open an experiment in `dir` (see [`Fresh`]).
fn open(
    id: &str,
    run: ResolvedRun,
    dir: &Path,
    fresh: Fresh<'_>,
    opts: &Options,
    metrics: Arc<Metrics>,
) -> Result<Opened> {
    let (restore, warm) = match fresh {
        Fresh::New(w) => (false, w),
        Fresh::Restore => (true, None),
    };
    let _span = tracing::info_span!("open_experiment", experiment = %id).entered();
    let cfg = &run.config;
    let device = concerto_sac::cpu_device();
    let layout = cfg.rollout.layout();
    let restoring = Checkpointer::exists(dir)?;
    // Every experiment is checkpointed when it is created: one without a checkpoint lost files.
    if restore && !restoring {
        return Err(Damage::new(
            &dir.join("checkpoint/state.bin"),
            None,
            "the learner state is missing",
        )
        .into());
    }
    let policies = dir.join("policies");
    if restore && !policies.is_dir() {
        return Err(Damage::new(&policies, None, "the policy store is missing").into());
    }
    let store = match PolicyStore::open(&policies) {
        Ok(s) => s,
        // Another process (a second learner on this data directory) holds it: not damage.
        Err(e) if e.is_locked() => return Err(e.into()),
        Err(e) => {
            return Err(Damage::new(
                &policies,
                None,
                format!("the policy store does not open: {e}"),
            )
            .into());
        }
    };
    // The store keeps the spec the experiment was created with: an experiment.json that parses
    // but says something else was changed or damaged.
    if restore
        && store
            .info::<concerto_experiment::RunSpec>("run_spec")?
            .is_some_and(|kept| kept != run.spec)
    {
        return Err(Damage::new(
            &dir.join("experiment.json"),
            None,
            "it differs from the spec the policy store keeps (edited or damaged)",
        )
        .into());
    }
    store.set_info("run_spec", &run.spec)?;
    store.set_info("run_config", cfg)?;
    let (session, wal_from, ckpt) = if restoring {
        let (l, h, ckpt) =
            Checkpointer::restore(dir, cfg.learner.clone(), &cfg.sac, layout, &device)
                .context("restoring the checkpoint")?;
        tracing::info!(experiment = %id, updates = l.sac().num_updates(), version = l.version(), replay = l.replay().len(), "checkpoint loaded");
        let book = SessionBook {
            ledger: h.ledger,
            reports: h.reports,
        };
        (Session::from_parts(run.clone(), l, book), h.wal_from, ckpt)
    } else {
        let mut session = Session::new(run.clone(), &device)?;
        if let Some(w) = warm {
            session.warm_start(&w.spec, &w.weights, w.from.clone())?;
        }
        (session, 1, Checkpointer::new(dir))
    };
    // Worker names before anything is replayed or written: a damaged names file stops here.
    let identities = Identities::open(Some(dir), opts.lease_ttl)?;
    let actor_spec = session.learner().sac().actor_spec().clone();
    store.set_info("actor_spec", &actor_spec)?;
    let wal_dir = dir.join("wal");
    let old: Vec<u64> = wal::segments(&wal_dir)?
        .into_iter()
        .filter(|&n| n >= wal_from)
        .collect();
    let next_segment = old.last().map_or(wal_from, |n| n + 1);
    let (version_tx, version_rx) = watch::channel(session.learner().version());
    let snapshot = Arc::new(Mutex::new(SessionStatus::default()));
    let failure = Arc::new(Mutex::new(None));
    let updates_at_open = session.learner().sac().num_updates();
    let mut core = Core {
        id: id.to_string(),
        session,
        store: store.clone(),
        // Opened for appending once the log is replayed (a damaged log gets no new segment).
        wal: Wal::open(&wal_dir, next_segment, false, opts.fsync)?,
        wal_buf: Vec::new(),
        metrics: metrics.experiment(id),
        snapshot: snapshot.clone(),
        version_tx,
        checkpoint_due: Arc::new(AtomicBool::new(false)),
        panic_on_batch: opts.panic_experiment.as_deref() == Some(id),
        ckpt,
        dir: dir.to_path_buf(),
        final_written: dir.join("summary.json").exists(),
        realtime: cfg.learner.pace == concerto_learner::Pace::Realtime,
        last_refresh: Instant::now(),
        stale: false,
        rate_from: (Instant::now(), updates_at_open),
        updates_per_second: Arc::new(AtomicU64::new(0)),
    };
    let replayed = replay_log(&mut core, &wal_dir, &old)?;
    core.wal = Wal::open(&wal_dir, next_segment, opts.wal, opts.fsync)?;
    // Versions only grow: versions published after the checkpoint are already in the store.
    let latest = store.latest()?.unwrap_or(0);
    {
        let Core {
            session,
            store,
            version_tx,
            metrics,
            ..
        } = &mut core;
        let mut fx = PublishFx {
            store,
            version_tx,
            metrics,
            id,
        };
        session.publish_pending(latest, &mut fx)?;
    }
    let version = core.session.learner().version();
    core.version_tx.send_replace(version);
    core.metrics.policy_version.set(version as i64);
    core.refresh();
    if replayed > 0 || !restoring {
        core.checkpoint()?;
    }
    let pid_1000hz = run.pid_1000hz_cost();
    let (tx, rx) = mpsc::channel(16);
    let exp = Arc::new(Experiment {
        updates_per_second: core.updates_per_second.clone(),
        id: id.to_string(),
        run_config_json: serde_json::to_string(&run.config)?,
        actor_spec_json: serde_json::to_string(&actor_spec)?,
        actor_spec,
        obs_dim: layout.obs_dim(),
        run,
        tx,
        snapshot,
        version: version_rx,
        store,
        checkpoint_due: core.checkpoint_due.clone(),
        identities: Mutex::new(identities),
        pid_1000hz,
        assigned: Mutex::new(Vec::new()),
        failure: failure.clone(),
    });
    core.metrics.set_pid_1000hz_cost(pid_1000hz);
    Ok(Opened {
        core,
        exp,
        rx,
        failure,
    })
}

/// Re-ingest what was acknowledged after the checkpoint (segments `segs` of the log), in the
/// order it was acknowledged: the learner is deterministic, so it reaches the same counters (and
/// weights) as before the crash. A torn tail of the newest segment is cut; damage anywhere stops
/// the experiment, naming the segment and offset. Returns the batches replayed.
fn replay_log(core: &mut Core, wal_dir: &Path, segs: &[u64]) -> Result<u64> {
    let mut replayed = 0;
    for (i, n) in segs.iter().enumerate() {
        let path = wal::segment_path(wal_dir, *n);
        let newest = i + 1 == segs.len();
        let end = wal::read_segment(&path, newest, |at, rec| {
            let b = v1::TransitionBatch::decode(rec).map_err(|e| {
                Damage::new(
                    &path,
                    Some(at),
                    format!("a record whose CRC holds does not decode as a batch: {e}"),
                )
            })?;
            match core.ingest(&b, true) {
                Ok(_) | Err(SessionError::Rejected { .. }) => {}
                Err(e) => {
                    return Err(PersistError::Invalid(format!(
                        "replaying the write-ahead log: {e}"
                    )));
                }
            }
            replayed += 1;
            Ok(())
        })?;
        if let Some(t) = end.torn {
            tracing::warn!(experiment = %core.id, segment = %path.display(), offset = t.offset, bytes = t.bytes, "the write-ahead log ends in a torn record (being written when the learner stopped, never acknowledged); cut");
            wal::cut(&path, t.offset)?;
        }
    }
    if replayed > 0 {
        tracing::info!(experiment = %core.id, batches = replayed, "write-ahead log replayed");
    }
    Ok(replayed)
}
