//! What `concerto learner repair` does: check a stopped learner's experiment for damage
//! ([`inspect`]), say what repairing it drops ([`Inspection::fixes`]) and repair it
//! ([`Inspection::apply`]).
//!
//! What can be repaired in place: a write-ahead log damaged in the middle (truncated at the
//! damage; the acknowledged batches after it are dropped and counted), a missing or unreadable
//! `experiment.json` (rewritten from the spec the policy store keeps; nothing dropped), a missing
//! or unreadable `workers.json` (reset: the worker names are dropped, so a worker registering by
//! name gets a new id). What cannot: the checkpoint (`checkpoint/state.bin` and the replay
//! segments it lists hold the networks and the replay, of which there is no other copy) and the
//! policy store; repair names them and exits with an error.

use std::path::{Path, PathBuf};

use concerto_experiment::RunSpec;
use concerto_persist::checkpoint::Checkpointer;
use concerto_persist::wal::{self, RepairPlan};
use concerto_persist::{PersistError, json};
use concerto_proto::v1;
use concerto_store::PolicyStore;
use prost::Message;

use crate::ServerError;
use crate::core::experiment_dir;
use crate::identity;
use crate::registry::check_id;

enum Fix {
    /// Rewrite `experiment.json` from the policy store's copy.
    Spec {
        why: String,
        spec: Box<RunSpec>,
    },
    /// Write an empty `workers.json`.
    Names {
        why: String,
    },
    Log(RepairPlan),
}

impl Fix {
    fn describe(&self) -> String {
        match self {
            Fix::Spec { why, .. } => {
                format!(
                    "{why}\n  repair: rewrite experiment.json from the spec the policy store keeps (drops nothing)"
                )
            }
            Fix::Names { why } => format!(
                "{why}\n  repair: write an empty workers.json (drops the worker names: a worker registering by name gets a new id; batches and replay are kept)"
            ),
            Fix::Log(p) => {
                let uncounted = if p.uncounted > 0 {
                    format!(
                        " ({} of them could not be decoded, so their transitions are not in the count)",
                        p.uncounted
                    )
                } else {
                    String::new()
                };
                format!(
                    "{}\n  repair: truncate {} at byte {} and delete {} later segment(s): drops {} acknowledged batch(es) with {} transitions{uncounted}",
                    p.damage,
                    wal::segment_path(std::path::Path::new("wal"), p.segment).display(),
                    p.damage.offset.unwrap_or(0),
                    p.later_segments.len(),
                    p.batches,
                    p.transitions,
                )
            }
        }
    }
}

/// Transitions in one log record (`None`: it does not decode as a batch).
fn transitions(rec: &[u8]) -> Option<u64> {
    v1::TransitionBatch::decode(rec)
        .ok()
        .map(|b| u64::from(b.count))
}

fn why(e: &PersistError) -> Option<String> {
    e.damage().map(ToString::to_string)
}

/// One experiment of a stopped learner, checked: what can be repaired in place and what cannot.
pub struct Inspection {
    dir: PathBuf,
    spec_path: PathBuf,
    fixes: Vec<Fix>,
    beyond: Vec<String>,
}

impl Inspection {
    /// The experiment's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// No damage found.
    pub fn is_clean(&self) -> bool {
        self.fixes.is_empty() && self.beyond.is_empty()
    }

    /// Each repairable damage and what its repair drops.
    pub fn fixes(&self) -> Vec<String> {
        self.fixes.iter().map(Fix::describe).collect()
    }

    /// Damage with no other copy to repair it from (the checkpoint, the policy store).
    pub fn beyond(&self) -> &[String] {
        &self.beyond
    }

    /// Apply every fix; refused while anything is beyond repair.
    pub fn apply(&self) -> Result<(), ServerError> {
        if !self.beyond.is_empty() {
            return Err(ServerError::Invalid(format!(
                "{} cannot be repaired in place",
                self.dir.display()
            )));
        }
        for f in &self.fixes {
            match f {
                Fix::Spec { spec, .. } => json::write(&self.spec_path, spec)?,
                Fix::Names { .. } => identity::create(&self.dir)?,
                Fix::Log(p) => wal::repair(&self.dir.join("wal"), p)?,
            }
        }
        Ok(())
    }
}

/// Check experiment `id` of the stopped learner whose data directory is `data`.
pub fn inspect(data: &Path, id: &str) -> Result<Inspection, ServerError> {
    check_id(id).map_err(|e| ServerError::Invalid(format!("--experiment: {e}")))?;
    let dir = experiment_dir(data, id);
    if !dir.is_dir() {
        return Err(ServerError::Invalid(format!(
            "no experiment directory {} (is --data the learner's data directory?)",
            dir.display()
        )));
    }
    let mut fixes = Vec::new();
    let mut beyond: Vec<String> = Vec::new();

    // The policy store first: it keeps the spec a damaged experiment.json is rebuilt from.
    let policies = dir.join("policies");
    let store = if policies.is_dir() {
        match PolicyStore::open(&policies) {
            Ok(s) => Some(s),
            Err(e) if e.is_locked() => {
                return Err(ServerError::Invalid(format!(
                    "the policy store {} is in use: stop the learner before repairing its experiments",
                    policies.display()
                )));
            }
            Err(e) => {
                beyond.push(format!("{}: does not open: {e}", policies.display()));
                None
            }
        }
    } else {
        beyond.push(format!("{} is missing", policies.display()));
        None
    };
    let spec_path = dir.join("experiment.json");
    let spec_why = match json::read::<RunSpec>(&spec_path) {
        Ok(Some(_)) => None,
        Ok(None) => Some(format!("{} is missing", spec_path.display())),
        Err(e) => Some(why(&e).ok_or(e)?),
    };
    if let Some(why) = spec_why {
        match store.as_ref().map(|s| s.info::<RunSpec>("run_spec")) {
            Some(Ok(Some(spec))) => fixes.push(Fix::Spec {
                why,
                spec: Box::new(spec),
            }),
            _ => beyond.push(format!(
                "{why}; the policy store holds no copy of the spec to rebuild it from"
            )),
        }
    }

    // Read as the learner reads it: valid JSON of another shape is damage too.
    if let Err(e) = identity::open(&dir, std::time::Duration::ZERO) {
        fixes.push(Fix::Names {
            why: why(&e).ok_or(e)?,
        });
    }

    let wal_from = match Checkpointer::verify(&dir) {
        Ok(h) => h.wal_from,
        Err(e) => {
            beyond.push(why(&e).ok_or(e)?);
            1
        }
    };
    if let Some(plan) = wal::plan_repair(&dir.join("wal"), wal_from, &transitions)? {
        fixes.push(Fix::Log(plan));
    }
    drop(store);
    Ok(Inspection {
        dir,
        spec_path,
        fixes,
        beyond,
    })
}
