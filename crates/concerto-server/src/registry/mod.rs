//! The learner's experiments by id: creation (the spec resolved before anything is written; the
//! files written in `experiments/.creating-ID` and renamed into place, so that after a crash at
//! any point an experiment is absent or complete), restoration at start (an experiment that
//! cannot come back is kept as failed — or damaged, when one of its files is not what was
//! written — with its reason, and every other one serves), lookup. `create.rs` and `restore.rs` hold the
//! first two; `errors.rs` turns a [`RegistryError`] into a gRPC status in one place.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, RwLock};

use concerto_experiment::{Limits, RunSpec};

use super::core::{Experiment, Options};
use super::metrics::Metrics;

mod create;
mod errors;
mod restore;

pub use errors::{RegistryError, check_id, identity_status, session_status};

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
    read_warm: crate::ReadWarm,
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
    pub fn new(
        data: PathBuf,
        opts: Options,
        limits: Limits,
        metrics: Arc<Metrics>,
        read_warm: crate::ReadWarm,
    ) -> Self {
        Registry {
            data,
            opts,
            limits,
            metrics,
            read_warm,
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

    /// The running experiment that most needs a worker for `worker --farm` (concerto-farm's
    /// [`concerto_farm::choose`] over the unfinished ones, by id). `Ok(None)`: none is running.
    /// The choice is held for a while (`Experiment::reserve`), so workers that start together
    /// spread.
    pub fn assign(&self) -> Result<Option<Arc<Experiment>>, RegistryError> {
        let now = std::time::Instant::now();
        let running: Vec<Arc<Experiment>> = self
            .rows()?
            .into_iter()
            .filter_map(|row| match row {
                Row::Live(e) if !e.status().finished => Some(e),
                _ => None,
            })
            .collect();
        let candidates = running.iter().map(|e| concerto_farm::Candidate {
            share: e.run.spec.worker_share.unwrap_or(1),
            have: e.workers_claimed(now),
        });
        Ok(concerto_farm::choose(candidates).map(|i| {
            let e = running[i].clone();
            e.reserve(now);
            e
        }))
    }
}
