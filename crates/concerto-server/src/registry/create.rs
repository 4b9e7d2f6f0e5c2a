//! Creating an experiment: the spec resolved and a warm start read before anything is written,
//! the files written in `experiments/.creating-ID` and renamed into place, so that an experiment
//! is absent or complete after a crash at any point.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use concerto_experiment::{RunSpec, WarmStartError};

use concerto_persist::sync_dir;

use crate::core::{self, Experiment};

use super::*;

impl Registry {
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
                let source = match w.experiment() {
                    Some(src) => Some(
                        self.get(src)
                            .map_err(|e| RegistryError::WarmStart(e.to_string()))?,
                    ),
                    None => None,
                };
                let read = self.read_warm.clone();
                let actor = tokio::task::spawn_blocking(move || {
                    read(&w, source.as_ref().map(|e| &e.store))
                })
                .await
                .map_err(|e| RegistryError::Internal(format!("reading the warm start: {e}")))?
                .map_err(RegistryError::WarmStart)?;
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
            let r = (|| -> crate::error::Result<Arc<Experiment>> {
                if tmp.exists() {
                    std::fs::remove_dir_all(&tmp)
                        .map_err(crate::ServerError::io("cannot remove", &tmp))?;
                }
                core::init(
                    &id2,
                    run.clone(),
                    &tmp,
                    warm.as_ref(),
                    &me.opts,
                    me.metrics.clone(),
                )?;
                std::fs::rename(&tmp, &dir)
                    .map_err(crate::ServerError::io("cannot rename into place", &tmp))?;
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
            tracing::error!(experiment = %id, "cannot create experiment: {e}");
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
}
