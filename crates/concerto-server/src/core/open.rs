//! Opening an experiment on disk: a new one (its files written, version 1 published, the first
//! checkpoint) or one restored from its checkpoint with its write-ahead log replayed.

use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::error::{Result, ServerError};
use concerto_experiment::{
    ResolvedRun, Session, SessionBook, SessionError, SessionStatus, WarmActor,
};
use concerto_proto::v1;
use concerto_store::PolicyStore;
use prost::Message;
use tokio::sync::{mpsc, watch};

use concerto_persist::checkpoint::Checkpointer;
use concerto_persist::wal::{self, Wal};
use concerto_persist::{Damage, PersistError, json};

use crate::identity;
use crate::metrics::Metrics;

use super::effects::PublishFx;
use super::thread::Core;
use super::*;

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
    std::fs::create_dir_all(dir).map_err(ServerError::io("cannot create", dir))?;
    json::write(&dir.join("experiment.json"), &run.spec)?;
    identity::create(dir)?;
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
        .spawn(move || core.run(rx, failure))
        .map_err(|source| ServerError::Thread {
            id: id.to_string(),
            source,
        })?;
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
        let (l, h, ckpt) = Checkpointer::restore(dir, cfg.learner.clone(), &cfg.sac, layout)
            .map_err(|e| ServerError::Restore(Box::new(e.into())))?;
        tracing::info!(experiment = %id, updates = l.sac().num_updates(), version = l.version(), replay = l.replay().len(), "checkpoint loaded");
        let book = SessionBook {
            ledger: h.ledger,
            reports: h.reports,
        };
        (Session::from_parts(run.clone(), l, book), h.wal_from, ckpt)
    } else {
        let mut session = Session::new(run.clone())?;
        if let Some(w) = warm {
            session.warm_start(&w.spec, &w.weights, w.from.clone())?;
        }
        (session, 1, Checkpointer::new(dir))
    };
    // Worker names before anything is replayed or written: a damaged names file stops here.
    let identities = identity::open(dir, opts.lease_ttl)?;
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
        assigned: Mutex::default(),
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
