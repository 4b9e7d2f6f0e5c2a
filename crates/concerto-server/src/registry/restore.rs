//! Restoring the experiments at start: each one serves as soon as its own checkpoint and log are
//! back; one that cannot come back is kept as failed, or damaged, with its reason.

use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

use concerto_experiment::{RunSpec, truncate};

use concerto_persist::{Damage, damage_in, json, sync_dir};

use crate::core::{self, Experiment};

use super::*;

impl Registry {
    /// List every experiment under DATA/experiments (each is then `Restoring`; leftovers of a
    /// creation that did not finish are deleted) and return what [`Registry::restore_each`] has
    /// to open. The caller marks the registry ready in between, so that each experiment serves as
    /// soon as its own restore is done, whatever the others' logs hold.
    pub fn list_for_restore(&self) -> crate::error::Result<Vec<(String, PathBuf)>> {
        let root = self.data.join("experiments");
        if !root.exists() {
            return Ok(Vec::new());
        }
        let mut highest = 0;
        let mut work = Vec::new();
        let listing = crate::ServerError::io("cannot list", &root);
        let entries = std::fs::read_dir(&root).map_err(listing)?;
        for e in entries {
            let dir = e
                .map_err(crate::ServerError::io("cannot list", &root))?
                .path();
            let Some(id) = dir.file_name().and_then(|n| n.to_str()).map(str::to_string) else {
                continue;
            };
            if id.starts_with(CREATING) && dir.is_dir() {
                // A creation the learner did not finish: never acknowledged, never served.
                tracing::warn!(dir = %dir.display(), "removing an experiment whose creation did not finish");
                std::fs::remove_dir_all(&dir)
                    .map_err(crate::ServerError::io("cannot remove", &dir))?;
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
                let damaged = damage_in(&e).is_some();
                // Reasons go to clients: paths are shown relative to the data directory.
                let reason =
                    truncate(&e.to_string(), 512).replace(&*self.data.to_string_lossy(), "DATA");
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
    ) -> (Option<RunSpec>, crate::error::Result<Arc<Experiment>>) {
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
                    Err(crate::ServerError::Invalid(format!(
                        "its spec no longer validates: {e}"
                    ))),
                );
            }
        };
        let r = core::start(id, run, dir, &self.opts, self.metrics.clone());
        (Some(spec), r)
    }
}
