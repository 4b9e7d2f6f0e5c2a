//! The learner's experiments by id: creation (the spec resolved before anything is written; the
//! files written in `experiments/.creating-ID` and renamed into place, so that after a crash at
//! any point an experiment is absent or complete), restoration at start (an experiment that
//! cannot come back is kept as failed — or damaged, when one of its files is not what was
//! written — with its reason, and every other one serves), lookup. [`RegistryError`] is turned into a gRPC status in one
//! place, [`From<RegistryError> for Status`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use concerto_experiment::{Limits, RunSpec, SessionError, SpecError, WarmStartError, truncate};
use thiserror::Error;
use tonic::Status;

use concerto_persist::{Damage, damage_in, json, sync_dir};

use super::core::{self, Experiment, Options};
use super::identity::IdentityError;
use super::metrics::Metrics;

/// Longest experiment id (bytes of `[A-Za-z0-9_-]`).
pub const MAX_ID: usize = 128;

#[derive(Debug, Error)]
pub enum RegistryError {
    #[error("the learner is listing its experiments; retry shortly")]
    NotReady,
    #[error(
        "experiment `{0}` is being restored (its checkpoint loaded and its log replayed); retry shortly"
    )]
    Restoring(String),
    #[error("experiment_id is empty")]
    EmptyId,
    #[error("experiment_id is {0} bytes; at most {MAX_ID} of [A-Za-z0-9_-] are accepted")]
    IdTooLong(usize),
    #[error("experiment_id has a character outside [A-Za-z0-9_-] at byte {0}")]
    IdCharacter(usize),
    #[error("no experiment `{0}` on this learner")]
    NotFound(String),
    #[error("experiment `{id}` has failed: {reason}")]
    Failed { id: String, reason: String },
    #[error(
        "experiment `{id}` is damaged and not served: {reason}; `concerto learner repair --data DIR --experiment {id}` says what a repair drops"
    )]
    Damaged { id: String, reason: String },
    #[error("invalid spec: {0}")]
    Invalid(#[from] SpecError),
    /// The warm start's source cannot be read on the learner, or is another network.
    #[error("invalid spec: warm_start: {0}")]
    WarmStart(String),
    #[error("experiment `{0}` exists with another spec")]
    Exists(String),
    #[error(
        "the learner holds {0} experiments, its --max-experiments; no more can be created (delete an experiment's directory, or run another learner)"
    )]
    Full(usize),
    #[error("{0}")]
    Unavailable(String),
    #[error("{0}")]
    Internal(String),
}

impl From<RegistryError> for Status {
    fn from(e: RegistryError) -> Status {
        let m = e.to_string();
        match e {
            RegistryError::NotReady
            | RegistryError::Restoring(_)
            | RegistryError::Unavailable(_) => Status::unavailable(m),
            RegistryError::EmptyId
            | RegistryError::IdTooLong(_)
            | RegistryError::IdCharacter(_)
            | RegistryError::Invalid(_)
            | RegistryError::WarmStart(_) => Status::invalid_argument(m),
            RegistryError::NotFound(_) => Status::not_found(m),
            RegistryError::Failed { .. } | RegistryError::Damaged { .. } => {
                Status::failed_precondition(m)
            }
            RegistryError::Exists(_) => Status::already_exists(m),
            RegistryError::Full(_) => Status::resource_exhausted(m),
            RegistryError::Internal(_) => Status::internal(m),
        }
    }
}

/// The status of a registration or batch refused for the worker's identity.
pub fn identity_status(e: &IdentityError) -> Status {
    let m = e.to_string();
    match e {
        IdentityError::BadName(_) => Status::invalid_argument(m),
        IdentityError::TooManyNames | IdentityError::TooManyLeases => Status::resource_exhausted(m),
        IdentityError::Held { .. } => Status::already_exists(m),
        IdentityError::IdOfName { .. }
        | IdentityError::LeaseLost { .. }
        | IdentityError::NotIssued { .. }
        | IdentityError::HeldWithoutLease { .. } => Status::failed_precondition(m),
        IdentityError::Io(_) => Status::unavailable(m),
    }
}

/// The status of a batch the session refused or could not take.
pub fn session_status(e: &SessionError) -> Status {
    match e {
        SessionError::Rejected { .. } => Status::invalid_argument(e.to_string()),
        SessionError::Unavailable(_) => Status::unavailable(e.to_string()),
        SessionError::Failed(_) => Status::failed_precondition(e.to_string()),
    }
}

/// Check an id from a peer without echoing it.
pub fn check_id(id: &str) -> Result<(), RegistryError> {
    if id.is_empty() {
        return Err(RegistryError::EmptyId);
    }
    if id.len() > MAX_ID {
        return Err(RegistryError::IdTooLong(id.len()));
    }
    match id
        .bytes()
        .position(|c| !(c.is_ascii_alphanumeric() || c == b'-' || c == b'_'))
    {
        Some(i) => Err(RegistryError::IdCharacter(i)),
        None => Ok(()),
    }
}

/// One experiment as [`Registry::rows`] lists it.
pub enum Row {
    Live(Arc<Experiment>),
    /// Found at start, its checkpoint and log not restored yet.
    Restoring(String),
    Failed {
        id: String,
        spec: Option<Box<RunSpec>>,
        reason: String,
        /// One of its files is damaged (state `damaged` rather than `failed`).
        damaged: bool,
    },
}

impl Row {
    pub fn id(&self) -> &str {
        match self {
            Row::Live(e) => &e.id,
            Row::Failed { id, .. } | Row::Restoring(id) => id,
        }
    }
}

#[derive(Clone)]
enum Entry {
    Running(Arc<Experiment>),
    /// Found at start; its restore is under way (each experiment serves once its own is done).
    Restoring,
    Failed {
        /// Boxed: a spec is large beside an `Arc`, and failed entries are rare.
        spec: Option<Box<RunSpec>>,
        reason: String,
        damaged: bool,
    },
}

pub struct Registry {
    pub data: PathBuf,
    pub opts: Options,
    pub limits: Limits,
    pub metrics: Arc<Metrics>,
    entries: RwLock<HashMap<String, Entry>>,
    ready: AtomicBool,
    /// Creations one at a time: two identical creates must not both start a thread.
    creating: tokio::sync::Mutex<()>,
    next_id: AtomicU64,
}

/// Where an experiment's files are written before they are renamed into place.
const CREATING: &str = ".creating-";

/// The `N` of a generated id `...-N`.
fn generated_suffix(id: &str) -> Option<u64> {
    id.rsplit_once('-')?.1.parse().ok()
}

impl Registry {
    pub fn new(data: PathBuf, opts: Options, limits: Limits, metrics: Arc<Metrics>) -> Self {
        Registry {
            data,
            opts,
            limits,
            metrics,
            entries: RwLock::new(HashMap::new()),
            ready: AtomicBool::new(false),
            creating: tokio::sync::Mutex::new(()),
            next_id: AtomicU64::new(1),
        }
    }

    fn ensure_ready(&self) -> Result<(), RegistryError> {
        if self.ready.load(Ordering::Acquire) {
            Ok(())
        } else {
            Err(RegistryError::NotReady)
        }
    }

    pub fn set_ready(&self) {
        self.ready.store(true, Ordering::Release);
    }

    fn entry(&self, id: &str) -> Option<Entry> {
        self.entries
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(id)
            .cloned()
    }

    fn insert(&self, id: String, e: Entry) {
        self.entries
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id, e);
    }

    /// A running experiment, or why not.
    pub fn get(&self, id: &str) -> Result<Arc<Experiment>, RegistryError> {
        self.ensure_ready()?;
        check_id(id)?;
        match self.entry(id) {
            None => Err(RegistryError::NotFound(id.to_string())),
            Some(Entry::Restoring) => Err(RegistryError::Restoring(id.to_string())),
            Some(Entry::Failed {
                reason,
                damaged: true,
                ..
            }) => Err(RegistryError::Damaged {
                id: id.to_string(),
                reason,
            }),
            Some(Entry::Failed { reason, .. }) => Err(RegistryError::Failed {
                id: id.to_string(),
                reason,
            }),
            Some(Entry::Running(e)) => match e.failure() {
                Some(reason) => Err(RegistryError::Failed {
                    id: id.to_string(),
                    reason,
                }),
                None => Ok(e),
            },
        }
    }

    /// Every running experiment (for checkpoints and shutdown).
    pub fn running(&self) -> Vec<Arc<Experiment>> {
        self.entries
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .values()
            .filter_map(|e| match e {
                Entry::Running(e) if e.failure().is_none() => Some(e.clone()),
                _ => None,
            })
            .collect()
    }

    /// Every experiment, sorted by id: running or finished ones with their handle, failed ones
    /// with their spec (if it could be read) and reason.
    pub fn rows(&self) -> Result<Vec<Row>, RegistryError> {
        self.ensure_ready()?;
        let mut rows: Vec<Row> = self
            .entries
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .map(|(id, e)| match e {
                Entry::Running(exp) => match exp.failure() {
                    None => Row::Live(exp.clone()),
                    Some(reason) => Row::Failed {
                        id: id.clone(),
                        spec: Some(Box::new(exp.run.spec.clone())),
                        reason,
                        damaged: false,
                    },
                },
                Entry::Restoring => Row::Restoring(id.clone()),
                Entry::Failed {
                    spec,
                    reason,
                    damaged,
                } => Row::Failed {
                    id: id.clone(),
                    spec: spec.clone(),
                    reason: reason.clone(),
                    damaged: *damaged,
                },
            })
            .collect();
        rows.sort_by(|a, b| a.id().cmp(b.id()));
        Ok(rows)
    }

    /// The running experiment that most needs a worker for `worker --farm`: the largest deficit
    /// of `worker_share` over live and recently assigned workers, then the fewest of those per
    /// share, then the lowest id. `Ok(None)`: none is running. The choice is reserved for a while
    /// (`Experiment::reserve`), so workers that start together spread.
    pub fn assign(&self) -> Result<Option<Arc<Experiment>>, RegistryError> {
        let now = std::time::Instant::now();
        let mut best: Option<(i64, u64, Arc<Experiment>)> = None;
        for row in self.rows()? {
            let Row::Live(e) = row else { continue };
            if e.status().finished {
                continue;
            }
            let share = i64::from(e.run.spec.worker_share.unwrap_or(1));
            let have = e.workers_claimed(now) as i64;
            // Per mille of the share taken: breaks ties between deficits.
            let load = (have as u64 * 1000) / share as u64;
            let better = match &best {
                None => true,
                Some((d, l, _)) => share - have > *d || (share - have == *d && load < *l),
            };
            if better {
                best = Some((share - have, load, e));
            }
        }
        Ok(best.map(|(_, _, e)| {
            e.reserve(now);
            e
        }))
    }

    /// Create an experiment (or find the same one). The spec is resolved, and so refused, before
    /// anything is written; a start that fails leaves nothing behind.
    pub async fn create(
        self: &Arc<Self>,
        spec: RunSpec,
        id: Option<String>,
    ) -> Result<String, RegistryError> {
        self.ensure_ready()?;
        let given = match id {
            Some(id) => {
                check_id(&id)?;
                Some(id)
            }
            None => None,
        };
        let run = spec.resolve(&self.limits)?;
        let _one = self.creating.lock().await;
        let id = match given {
            Some(id) => id,
            None => self.fresh_id(&spec),
        };
        match self.entry(&id) {
            Some(Entry::Running(e)) if e.run.spec == spec => return Ok(id),
            Some(Entry::Failed { spec: Some(s), .. }) if *s == spec => {
                return Err(self.get(&id).err().unwrap_or(RegistryError::Exists(id)));
            }
            Some(Entry::Restoring) => return Err(RegistryError::Restoring(id)),
            Some(_) => return Err(RegistryError::Exists(id)),
            None => {}
        }
        let held = self.entries.read().unwrap_or_else(|e| e.into_inner()).len();
        if held >= self.opts.max_experiments {
            return Err(RegistryError::Full(self.opts.max_experiments));
        }
        // The source is read on this machine (a path the learner sees) and checked against the
        // new experiment's actor before anything is written.
        let warm = match spec.warm_start.clone() {
            Some(w) => {
                let ours = run.actor_spec();
                // `experiment:ID`: one of this learner's experiments, read from its open store.
                let source = match w.source.strip_prefix(crate::warm::EXPERIMENT_PREFIX) {
                    Some(src) => Some(
                        self.get(src)
                            .map_err(|e| RegistryError::WarmStart(e.to_string()))?,
                    ),
                    None => None,
                };
                let actor = tokio::task::spawn_blocking(move || match source {
                    Some(e) => crate::warm::read_store(&e.store, &w.source, &w),
                    None => crate::warm::read(&w),
                })
                .await
                .map_err(|e| RegistryError::Internal(format!("reading the warm start: {e}")))?
                .map_err(|e| RegistryError::WarmStart(format!("{e:#}")))?;
                WarmStartError::check(&actor.spec, &ours)
                    .map_err(|e| RegistryError::WarmStart(e.to_string()))?;
                Some(actor)
            }
            None => None,
        };
        let dir = core::experiment_dir(&self.data, &id);
        if dir.exists() {
            // A directory the registry does not know: not ours to reuse.
            return Err(RegistryError::Exists(id));
        }
        let me = self.clone();
        let id2 = id.clone();
        let exp = tokio::task::spawn_blocking(move || {
            let root = me.data.join("experiments");
            let tmp = root.join(format!("{CREATING}{id2}"));
            let r = (|| -> anyhow::Result<Arc<Experiment>> {
                if tmp.exists() {
                    std::fs::remove_dir_all(&tmp)?;
                }
                core::init(
                    &id2,
                    run.clone(),
                    &tmp,
                    warm.as_ref(),
                    &me.opts,
                    me.metrics.clone(),
                )?;
                std::fs::rename(&tmp, &dir)?;
                sync_dir(&root)?;
                core::start(&id2, run, &dir, &me.opts, me.metrics.clone())
            })();
            if r.is_err() {
                let _ = std::fs::remove_dir_all(&tmp);
                let _ = std::fs::remove_dir_all(&dir);
            }
            r
        })
        .await
        .map_err(|e| RegistryError::Internal(format!("creating the experiment: {e}")))?
        .map_err(|e| {
            tracing::error!(experiment = %id, "cannot create experiment: {e:#}");
            RegistryError::Internal(
                "the learner could not start the experiment (see its log)".into(),
            )
        })?;
        self.insert(id.clone(), Entry::Running(exp));
        tracing::info!(experiment = %id, "experiment created");
        Ok(id)
    }

    /// A generated id no experiment has or had on this learner: `CONDITION-seedSEED-N`, N above
    /// every generated suffix seen (the counter starts above the highest on disk at restore).
    fn fresh_id(&self, spec: &RunSpec) -> String {
        loop {
            let n = self.next_id.fetch_add(1, Ordering::Relaxed);
            let id = format!("{}-seed{}-{n}", spec.condition, spec.seed);
            if self.entry(&id).is_none() && !core::experiment_dir(&self.data, &id).exists() {
                return id;
            }
        }
    }

    /// List every experiment under DATA/experiments (each is then `Restoring`; leftovers of a
    /// creation that did not finish are deleted) and return what [`Registry::restore_each`] has
    /// to open. The caller marks the registry ready in between, so that each experiment serves as
    /// soon as its own restore is done, whatever the others' logs hold.
    pub fn list_for_restore(&self) -> anyhow::Result<Vec<(String, PathBuf)>> {
        let root = self.data.join("experiments");
        if !root.exists() {
            return Ok(Vec::new());
        }
        let mut highest = 0;
        let mut work = Vec::new();
        for e in std::fs::read_dir(&root)? {
            let dir = e?.path();
            let Some(id) = dir.file_name().and_then(|n| n.to_str()).map(str::to_string) else {
                continue;
            };
            if id.starts_with(CREATING) && dir.is_dir() {
                // A creation the learner did not finish: never acknowledged, never served.
                tracing::warn!(dir = %dir.display(), "removing an experiment whose creation did not finish");
                std::fs::remove_dir_all(&dir)?;
                continue;
            }
            if check_id(&id).is_err() || !dir.is_dir() {
                tracing::warn!(dir = %dir.display(), "not an experiment directory; skipped");
                continue;
            }
            highest = highest.max(generated_suffix(&id).unwrap_or(0));
            self.insert(id.clone(), Entry::Restoring);
            work.push((id, dir));
        }
        self.next_id.fetch_max(highest + 1, Ordering::Relaxed);
        sync_dir(&root)?;
        work.sort();
        Ok(work)
    }

    /// Open the listed experiments, as many at once as there are cores. One that cannot be
    /// restored is kept as failed or damaged (logged, counted, answered FAILED_PRECONDITION); it
    /// never stops the others.
    pub fn restore_each(&self, work: Vec<(String, PathBuf)>) {
        let queue = Mutex::new(work.into_iter());
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        std::thread::scope(|s| {
            for _ in 0..threads {
                s.spawn(|| {
                    loop {
                        let next = queue.lock().unwrap_or_else(|e| e.into_inner()).next();
                        let Some((id, dir)) = next else { return };
                        self.restore_into_place(id, &dir);
                    }
                });
            }
        });
    }

    fn restore_into_place(&self, id: String, dir: &Path) {
        let (spec, r) = self.restore_one(&id, dir);
        match r {
            Ok(exp) => self.insert(id, Entry::Running(exp)),
            Err(e) => {
                let damaged = e.chain().any(|c| damage_in(c).is_some());
                // Reasons go to clients: paths are shown relative to the data directory.
                let reason =
                    truncate(&format!("{e:#}"), 512).replace(&*self.data.to_string_lossy(), "DATA");
                let state = if damaged { "damaged" } else { "failed" };
                tracing::error!(experiment = %id, state, "cannot restore: {reason}");
                eprintln!("learner: experiment `{id}` cannot be restored ({state}): {reason}");
                self.metrics.experiment_failed_to_open(damaged);
                self.insert(
                    id,
                    Entry::Failed {
                        spec: spec.map(Box::new),
                        reason,
                        damaged,
                    },
                );
            }
        }
    }

    fn restore_one(
        &self,
        id: &str,
        dir: &Path,
    ) -> (Option<RunSpec>, anyhow::Result<Arc<Experiment>>) {
        let path = dir.join("experiment.json");
        let spec: RunSpec = match json::read(&path) {
            Ok(Some(s)) => s,
            Ok(None) => {
                return (
                    None,
                    Err(Damage::new(&path, None, "the experiment's spec is missing").into()),
                );
            }
            Err(e) => return (None, Err(e.into())),
        };
        let run = match spec.resolve(&self.limits) {
            Ok(r) => r,
            Err(e) => {
                return (
                    Some(spec),
                    Err(anyhow::anyhow!("its spec no longer validates: {e}")),
                );
            }
        };
        let r = core::start(id, run, dir, &self.opts, self.metrics.clone());
        (Some(spec), r)
    }
}
