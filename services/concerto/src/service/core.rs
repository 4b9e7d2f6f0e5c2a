//! One experiment on the learner: a dedicated thread owns the `Learner` (replay, SAC, composer), the
//! policy store, the ledger and the write-ahead log; gRPC handlers talk to it through a bounded
//! command channel. Because the thread runs the updates owed after each batch before it takes the
//! next one, the update-to-data ratio holds whatever the workers do: a full channel is backpressure on
//! their streams.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result};
use concerto_learner::{Admission, Learner, Ledger, Publication};
use concerto_proto::v1;
use concerto_store::PolicyStore;
use prost::Message;
use tokio::sync::{mpsc, oneshot, watch};
use tonic::Status;

use super::checkpoint::{self, Header};
use super::metrics::{ExperimentMetrics, Metrics};
use super::run_config::{RunConfig, resolve};
use super::wal::{self, Wal};

/// What the learner keeps of a worker besides its ledger entry.
#[derive(Debug, Clone, Copy, Default)]
pub struct WorkerReport {
    pub avg_reward: Option<f64>,
    pub policy_version: u64,
}

/// Read-mostly view of an experiment, refreshed by its thread after every command.
#[derive(Debug, Clone, Default)]
pub struct Snapshot {
    pub learner_step: u64,
    pub policy_version: u64,
    pub replay_size: u64,
    pub accepted: u64,
    pub best_avg_reward: Option<f64>,
    pub current_avg_reward: Option<f64>,
    pub ledger: Ledger,
    pub reports: BTreeMap<u32, WorkerReport>,
}

pub enum Cmd {
    Ingest(
        Box<v1::TransitionBatch>,
        oneshot::Sender<Result<v1::PushAck, Status>>,
    ),
    Checkpoint(Option<oneshot::Sender<Result<()>>>),
    Shutdown(oneshot::Sender<Result<()>>),
}

/// The handle gRPC handlers hold.
pub struct Experiment {
    pub id: String,
    pub spec: v1::ExperimentSpec,
    pub run_config_json: String,
    pub actor_spec_json: String,
    pub obs_dim: usize,
    pub tx: mpsc::Sender<Cmd>,
    pub snapshot: Arc<Mutex<Snapshot>>,
    pub version: watch::Receiver<u64>,
    pub store: PolicyStore,
}

/// Learner-wide options.
#[derive(Debug, Clone)]
pub struct Options {
    pub wal: bool,
}

pub fn experiment_dir(data: &Path, id: &str) -> PathBuf {
    data.join("experiments").join(id)
}

/// Resolve an experiment spec to a run configuration (as `concerto train` does with its flags).
pub fn run_config(spec: &v1::ExperimentSpec, dir: &Path) -> Result<RunConfig> {
    let preset = if spec.preset.is_empty() {
        "default"
    } else {
        spec.preset.as_str()
    };
    let file = if spec.config_toml.is_empty() {
        None
    } else {
        let p = dir.join("config.toml");
        std::fs::write(&p, &spec.config_toml)?;
        Some(p)
    };
    let mut cfg = resolve(preset, file.as_deref())?;
    cfg.sac.seed = spec.seed;
    if !spec.controller.is_empty() {
        cfg.rollout.controller = spec
            .controller
            .parse()
            .map_err(|e: String| anyhow::anyhow!("controller: {e}"))?;
    }
    if !spec.actor.is_empty() {
        cfg.sac.actor = spec.actor.parse().map_err(|e: String| anyhow::anyhow!(e))?;
    }
    if spec.no_composer {
        cfg.learner.composer = None;
    }
    Ok(cfg)
}

struct Core {
    id: String,
    dir: PathBuf,
    learner: Learner,
    store: PolicyStore,
    ledger: Ledger,
    wal: Wal,
    /// Reused encoding buffer of the write-ahead log.
    wal_buf: Vec<u8>,
    reports: BTreeMap<u32, WorkerReport>,
    best_avg: Option<f64>,
    metrics: ExperimentMetrics,
    snapshot: Arc<Mutex<Snapshot>>,
    version_tx: watch::Sender<u64>,
    replaying: bool,
}

fn invalid(b: &v1::TransitionBatch, what: impl std::fmt::Display) -> Status {
    Status::invalid_argument(format!(
        "batch {} of worker {}: {what}; nothing of it was stored",
        b.sequence, b.worker_id
    ))
}

impl Core {
    fn ingest(&mut self, b: &v1::TransitionBatch) -> Result<v1::PushAck, Status> {
        let _span = tracing::debug_span!(
            "ingest",
            worker = b.worker_id,
            seq = b.sequence,
            n = b.count
        )
        .entered();
        if b.sequence == 0 {
            return Err(invalid(b, "sequence numbers start at 1"));
        }
        if self.ledger.admit(b.worker_id, b.sequence) == Admission::Duplicate {
            let e = self.ledger.entry(b.worker_id);
            return Ok(v1::PushAck {
                worker_id: b.worker_id,
                sequence: b.sequence,
                accepted: 0,
                duplicate: true,
                worker_accepted_transitions: e.accepted,
                latest_version: self.learner.version(),
            });
        }
        let flat = concerto_proto::as_flat(b);
        flat.validate(self.learner.obs_dim(), 4)
            .map_err(|e| invalid(b, e))?;
        if !self.replaying {
            // One reused buffer: a fresh ~300 B-per-transition Vec per batch costs page faults.
            self.wal_buf.clear();
            b.encode(&mut self.wal_buf)
                .map_err(|e| Status::internal(format!("encoding the batch: {e}")))?;
            self.wal
                .append(&self.wal_buf)
                .map_err(|e| Status::unavailable(format!("write-ahead log: {e:#}")))?;
        }
        let n = self.learner.ingest_flat(&flat).map_err(|e| invalid(b, e))?;
        self.ledger.record(b.worker_id, b.sequence, n);
        let r = self.reports.entry(b.worker_id).or_default();
        r.policy_version = b.policy_version;
        // Unset, NaN or infinite: none (the worker has no average yet); keep the last one.
        let avg = concerto_proto::avg_reward(b);
        if avg.is_some() {
            r.avg_reward = avg;
        }
        // `worker_batch` takes an f64 and skips a non-finite one: NaN stands for none there.
        self.metrics
            .worker_batch(b.worker_id, n as u64, avg.unwrap_or(f64::NAN), b.env_steps);
        let ack = v1::PushAck {
            worker_id: b.worker_id,
            sequence: b.sequence,
            accepted: n as u32,
            duplicate: false,
            worker_accepted_transitions: self.ledger.entry(b.worker_id).accepted,
            latest_version: self.learner.version(),
        };
        Ok(ack)
    }

    /// The updates owed by the update-to-data ratio, then the publish step.
    fn train(&mut self) -> Result<()> {
        let before = self.learner.sac().num_updates();
        {
            let _span = tracing::debug_span!("train", experiment = %self.id).entered();
            self.learner.train()?;
        }
        self.metrics
            .sac_updates
            .inc_by(self.learner.sac().num_updates() - before);
        while let Some(p) = self.learner.maybe_publish()? {
            self.publish(&p)?;
        }
        Ok(())
    }

    fn publish(&mut self, p: &Publication) -> Result<()> {
        let latest = self.store.latest()?.unwrap_or(0);
        if p.lineage.version > latest {
            self.store.put(p.lineage.version, &p.lineage, &p.weights)?;
            tracing::info!(experiment = %self.id, version = p.lineage.version, branch = %p.lineage.branch, "published");
        }
        self.metrics.policy_version.set(p.lineage.version as i64);
        self.version_tx.send_replace(p.lineage.version);
        Ok(())
    }

    fn refresh(&mut self) {
        let avgs: Vec<f64> = self.reports.values().filter_map(|r| r.avg_reward).collect();
        let current = (!avgs.is_empty()).then(|| avgs.iter().sum::<f64>() / avgs.len() as f64);
        if let Some(c) = current
            && self.best_avg.is_none_or(|b| c < b)
            && self.reports.values().all(|r| r.avg_reward.is_some())
        {
            self.best_avg = Some(c);
        }
        if let Some(b) = self.best_avg {
            self.metrics.set_best_avg_reward(b);
        }
        let replay = self.learner.sac().replay().len() as u64;
        self.metrics.replay_size.set(replay as i64);
        let mut s = self.snapshot.lock().unwrap_or_else(|e| e.into_inner());
        s.learner_step = self.learner.sac().num_updates();
        s.policy_version = self.learner.version();
        s.replay_size = replay;
        s.accepted = self.learner.accepted();
        s.best_avg_reward = self.best_avg;
        s.current_avg_reward = current;
        s.ledger = self.ledger.clone();
        s.reports = self.reports.clone();
    }

    fn checkpoint(&mut self) -> Result<()> {
        let _span = tracing::info_span!("checkpoint", experiment = %self.id).entered();
        let t = Instant::now();
        let wal_from = self.wal.rotate()?;
        let ck = self.learner.checkpoint();
        let header = Header {
            counters: ck.counters.clone(),
            ledger: self.ledger.clone(),
            wal_from,
            best_avg_reward: self.best_avg,
            obs_dim: 0,
            act_dim: 0,
            replay_len: 0,
        };
        checkpoint::write(&self.dir.join("checkpoint.bin"), &ck, header)?;
        self.store.flush()?;
        self.wal.prune(wal_from)?;
        self.metrics
            .checkpoint_duration
            .observe(t.elapsed().as_secs_f64());
        tracing::info!(experiment = %self.id, updates = self.learner.sac().num_updates(), replay = ck.replay.rew.len(), secs = t.elapsed().as_secs_f64(), "checkpoint written");
        Ok(())
    }

    fn run(mut self, mut rx: mpsc::Receiver<Cmd>) {
        while let Some(cmd) = rx.blocking_recv() {
            match cmd {
                Cmd::Ingest(b, reply) => {
                    let r = self.ingest(&b);
                    let ok = r.as_ref().is_ok_and(|a| !a.duplicate);
                    match &r {
                        Err(_) => self.metrics.batches_rejected.inc(),
                        Ok(a) if a.duplicate => self.metrics.batches_duplicate.inc(),
                        Ok(_) => {}
                    }
                    let _ = reply.send(r);
                    if ok && let Err(e) = self.train() {
                        tracing::error!(experiment = %self.id, "training failed: {e:#}");
                    }
                    self.refresh();
                }
                Cmd::Checkpoint(reply) => {
                    let r = self.checkpoint();
                    if let Err(e) = &r {
                        self.metrics.checkpoint_failures.inc();
                        tracing::error!(experiment = %self.id, "checkpoint failed: {e:#}");
                    }
                    if let Some(reply) = reply {
                        let _ = reply.send(r);
                    }
                }
                Cmd::Shutdown(reply) => {
                    let r = self.checkpoint();
                    let _ = reply.send(r);
                    return;
                }
            }
        }
    }
}

/// Open (create or restore) an experiment in `dir` and start its thread.
pub fn start(
    id: &str,
    spec: v1::ExperimentSpec,
    dir: &Path,
    opts: &Options,
    metrics: Arc<Metrics>,
) -> Result<Arc<Experiment>> {
    let _span = tracing::info_span!("open_experiment", experiment = %id).entered();
    std::fs::create_dir_all(dir)?;
    let cfg = run_config(&spec, dir)?;
    let device = concerto_sac::cpu_device();
    let layout = cfg.rollout.layout();
    let store = PolicyStore::open(&dir.join("policies"))?;
    store.set_info("experiment_spec", &spec_json(&spec))?;
    store.set_info("run_config", &cfg)?;
    let ck_path = dir.join("checkpoint.bin");
    let (learner, ledger, wal_from, best) = if ck_path.exists() {
        let (ck, h) = checkpoint::read(&ck_path)?;
        let l = Learner::restore(cfg.learner.clone(), &cfg.sac, layout, &device, &ck)
            .context("restoring the checkpoint")?;
        tracing::info!(experiment = %id, updates = l.sac().num_updates(), version = l.version(), replay = ck.replay.rew.len(), "checkpoint loaded");
        (l, h.ledger, h.wal_from, h.best_avg_reward)
    } else {
        (
            Learner::new(cfg.learner.clone(), &cfg.sac, layout, &device)?,
            Ledger::default(),
            1,
            None,
        )
    };
    let spec_actor = learner.sac().actor_spec().clone();
    store.set_info("actor_spec", &spec_actor)?;
    let wal_dir = dir.join("wal");
    let old: Vec<u64> = wal::segments(&wal_dir)?
        .into_iter()
        .filter(|&n| n >= wal_from)
        .collect();
    let next_segment = old.last().map_or(wal_from, |n| n + 1);
    let (version_tx, version_rx) = watch::channel(learner.version());
    let snapshot = Arc::new(Mutex::new(Snapshot::default()));
    let mut core = Core {
        id: id.to_string(),
        dir: dir.to_path_buf(),
        learner,
        store: store.clone(),
        ledger,
        wal: Wal::open(&wal_dir, next_segment, opts.wal)?,
        wal_buf: Vec::new(),
        reports: BTreeMap::new(),
        best_avg: best,
        metrics: metrics.experiment(id),
        snapshot: snapshot.clone(),
        version_tx,
        replaying: true,
    };
    // Re-ingest what was acknowledged after the checkpoint, in the order it was acknowledged: the
    // learner is deterministic, so it reaches the same counters (and weights) as before the crash.
    let mut replayed = 0usize;
    for n in &old {
        for rec in wal::read_segment(&wal::segment_path(&wal_dir, *n))? {
            let b =
                v1::TransitionBatch::decode(rec.as_slice()).context("write-ahead log record")?;
            if core.ingest(&b).is_ok_and(|a| !a.duplicate) {
                core.train()?;
            }
            replayed += 1;
        }
    }
    core.replaying = false;
    if replayed > 0 {
        tracing::info!(experiment = %id, batches = replayed, "write-ahead log replayed");
    }
    // Versions only grow: versions published after the checkpoint are already in the store.
    let latest = store.latest()?.unwrap_or(0);
    core.learner.raise_version_floor(latest);
    if let Some(p) = core.learner.maybe_publish()? {
        core.publish(&p)?;
    }
    core.version_tx.send_replace(core.learner.version());
    core.metrics
        .policy_version
        .set(core.learner.version() as i64);
    core.refresh();
    if replayed > 0 || !ck_path.exists() {
        core.checkpoint()?;
    }
    let (tx, rx) = mpsc::channel(16);
    let exp = Arc::new(Experiment {
        id: id.to_string(),
        spec,
        run_config_json: serde_json::to_string(&cfg)?,
        actor_spec_json: serde_json::to_string(&spec_actor)?,
        obs_dim: layout.obs_dim(),
        tx,
        snapshot,
        version: version_rx,
        store,
    });
    std::thread::Builder::new()
        .name(format!("learner-{id}"))
        .spawn(move || core.run(rx))?;
    Ok(exp)
}

pub fn spec_json(s: &v1::ExperimentSpec) -> serde_json::Value {
    serde_json::json!({
        "condition": s.condition, "controller": s.controller, "preset": s.preset, "config_toml": s.config_toml,
        "seed": s.seed, "actor": s.actor, "no_composer": s.no_composer,
    })
}

pub fn spec_from_json(v: &serde_json::Value) -> v1::ExperimentSpec {
    let s = |k: &str| {
        v.get(k)
            .and_then(|x| x.as_str())
            .unwrap_or_default()
            .to_string()
    };
    v1::ExperimentSpec {
        condition: s("condition"),
        controller: s("controller"),
        preset: s("preset"),
        config_toml: s("config_toml"),
        seed: v.get("seed").and_then(|x| x.as_u64()).unwrap_or(0),
        actor: s("actor"),
        no_composer: v
            .get("no_composer")
            .and_then(|x| x.as_bool())
            .unwrap_or(false),
    }
}
