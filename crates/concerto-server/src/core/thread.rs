//! The experiment's thread: its command loop, ingestion, the realtime pace's training between
//! batches, checkpoints and the status it publishes.

use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::error::{Result, ServerError};
use concerto_experiment::{BatchIn, Session, SessionError, SessionStatus};
use concerto_proto::v1;
use concerto_store::PolicyStore;
use tokio::sync::{mpsc, watch};

use concerto_persist::checkpoint::{Checkpointer, Header};
use concerto_persist::json;
use concerto_persist::wal::Wal;

use crate::metrics::ExperimentMetrics;

use super::effects::{PublishFx, ServiceEffects};
use super::*;

/// What the thread does next.
pub(super) enum Work {
    Cmd(Cmd),
    /// Realtime pace, nothing waiting: one owed update.
    Train,
}

/// How often the realtime pace refreshes the status snapshot while it trains between batches.
pub(super) const REFRESH_EVERY: std::time::Duration = std::time::Duration::from_millis(100);

/// Updates/s over windows of at least this long (`GetExperiment`'s `updates_per_second`).
pub(super) const RATE_WINDOW: std::time::Duration = std::time::Duration::from_secs(1);

pub(super) struct Core {
    pub(super) id: String,
    pub(super) session: Session,
    pub(super) store: PolicyStore,
    pub(super) wal: Wal,
    pub(super) wal_buf: Vec<u8>,
    pub(super) metrics: ExperimentMetrics,
    pub(super) snapshot: Arc<Mutex<SessionStatus>>,
    pub(super) version_tx: watch::Sender<u64>,
    pub(super) checkpoint_due: Arc<AtomicBool>,
    pub(super) panic_on_batch: bool,
    pub(super) ckpt: Checkpointer,
    pub(super) dir: PathBuf,
    /// The final summary of a finished experiment is on disk.
    pub(super) final_written: bool,
    /// `[learner] pace = "realtime"`.
    pub(super) realtime: bool,
    pub(super) last_refresh: Instant,
    /// Metrics and rates lag the snapshot (batches came within [`REFRESH_EVERY`] of a refresh).
    pub(super) stale: bool,
    /// (start of the current window, updates then) of the updates/s estimate.
    pub(super) rate_from: (Instant, u64),
    /// Updates/s over the last window, as f64 bits (read by `GetExperiment`).
    pub(super) updates_per_second: Arc<AtomicU64>,
}

impl Core {
    /// One batch through the session; `replaying` = re-ingesting the write-ahead log at restore.
    pub(super) fn ingest(&mut self, b: &v1::TransitionBatch, replaying: bool) -> IngestReply {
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
    pub(super) fn train_between(&mut self) {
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
    pub(super) fn refresh_after(&mut self, worker: u32) {
        if self.last_refresh.elapsed() >= REFRESH_EVERY {
            self.refresh();
            return;
        }
        let mut snap = self.snapshot.lock().unwrap_or_else(|e| e.into_inner());
        self.session.update_status(&mut snap, worker);
        self.stale = true;
    }

    pub(super) fn refresh(&mut self) {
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
    pub(super) fn checkpoint(&mut self) -> Result<()> {
        let _span = tracing::info_span!("checkpoint", experiment = %self.id).entered();
        let t = Instant::now();
        let l = self.session.learner();
        // A state the restore would refuse is never written: the last good checkpoint stays.
        if !l.sac().is_finite() {
            return Err(ServerError::Invalid(
                "the learner's weights are no longer finite (training diverged); not checkpointed"
                    .into(),
            ));
        }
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
    pub(super) fn finish(&mut self) -> Result<()> {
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

    pub(super) fn finish_logged(&mut self) {
        if let Err(e) = self.finish() {
            tracing::error!(experiment = %self.id, "writing the final summary failed: {e}");
        }
    }

    pub(super) fn checkpoint_logged(&mut self) {
        if let Err(e) = self.checkpoint() {
            self.metrics.checkpoint_failures.inc();
            tracing::error!(experiment = %self.id, "checkpoint failed: {e}");
        }
    }

    /// Handle one command; `false` ends the thread.
    pub(super) fn handle(&mut self, cmd: Cmd) -> bool {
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
    pub(super) fn next(&self, rx: &mut mpsc::Receiver<Cmd>) -> Option<Work> {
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

    pub(super) fn work(&mut self, w: Work) -> bool {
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

    pub(super) fn run(mut self, mut rx: mpsc::Receiver<Cmd>, failure: Arc<Mutex<Option<String>>>) {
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
