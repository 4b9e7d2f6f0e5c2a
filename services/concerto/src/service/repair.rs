//! `concerto learner repair --data DIR --experiment ID [--yes]`: check a stopped learner's
//! experiment for damage, say what repairing it drops, and (with `--yes`) repair it.
//!
//! What can be repaired in place: a write-ahead log damaged in the middle (truncated at the
//! damage; the acknowledged batches after it are dropped and counted), a missing or unreadable
//! `experiment.json` (rewritten from the spec the policy store keeps; nothing dropped), a missing
//! or unreadable `workers.json` (reset: the worker names are dropped, so a worker registering by
//! name gets a new id). What cannot: the checkpoint (`checkpoint/state.bin` and the replay
//! segments it lists hold the networks and the replay, of which there is no other copy) and the
//! policy store; repair names them and exits with an error.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use concerto_experiment::RunSpec;
use concerto_persist::checkpoint::Checkpointer;
use concerto_persist::wal::{self, RepairPlan};
use concerto_persist::{PersistError, json};
use concerto_proto::v1;
use concerto_store::PolicyStore;
use prost::Message;

use super::core::experiment_dir;
use super::identity;
use super::registry::check_id;
use super::server::LearnerArgs;

/// `concerto learner [repair]`.
#[derive(Args, Debug)]
#[command(subcommand_negates_reqs = true, args_conflicts_with_subcommands = true)]
pub struct LearnerCommand {
    #[command(subcommand)]
    pub action: Option<LearnerAction>,
    #[command(flatten)]
    pub serve: LearnerArgs,
}

#[derive(Subcommand, Debug)]
pub enum LearnerAction {
    /// Check a stopped learner's experiment for damage, say what repairing it drops, and (with
    /// --yes) repair it.
    Repair(RepairArgs),
}

#[derive(Args, Debug)]
pub struct RepairArgs {
    /// The learner's data directory (the learner must not be running on it).
    #[arg(long)]
    pub data: PathBuf,
    /// The damaged experiment's id.
    #[arg(long)]
    pub experiment: String,
    /// Apply the repair (without it, only say what it would drop).
    #[arg(long)]
    pub yes: bool,
}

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

pub fn run(a: RepairArgs) -> Result<()> {
    check_id(&a.experiment).map_err(|e| anyhow::anyhow!("--experiment: {e}"))?;
    let dir = experiment_dir(&a.data, &a.experiment);
    anyhow::ensure!(
        dir.is_dir(),
        "no experiment directory {} (is --data the learner's data directory?)",
        dir.display()
    );
    let mut fixes = Vec::new();
    let mut beyond: Vec<String> = Vec::new();

    // The policy store first: it keeps the spec a damaged experiment.json is rebuilt from.
    let policies = dir.join("policies");
    let store = if policies.is_dir() {
        match PolicyStore::open(&policies) {
            Ok(s) => Some(s),
            Err(e) if e.is_locked() => bail!(
                "the policy store {} is in use: stop the learner before repairing its experiments",
                policies.display()
            ),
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

    let id = &a.experiment;
    if fixes.is_empty() && beyond.is_empty() {
        println!("experiment `{id}`: no damage found");
        return Ok(());
    }
    for f in &fixes {
        println!("{}", f.describe());
    }
    if !beyond.is_empty() {
        for b in &beyond {
            println!("{b}\n  repair: not possible in place (there is no other copy of it)");
        }
        bail!(
            "experiment `{id}` cannot be repaired in place: restore its directory from a backup, or delete {} to drop it",
            dir.display()
        );
    }
    if !a.yes {
        println!("nothing changed: run again with --yes to apply");
        return Ok(());
    }
    for f in &fixes {
        match f {
            Fix::Spec { spec, .. } => json::write(&spec_path, spec)?,
            Fix::Names { .. } => identity::create(&dir)?,
            Fix::Log(p) => wal::repair(&dir.join("wal"), p).context("truncating the log")?,
        }
    }
    println!("experiment `{id}` repaired: the learner serves it at its next start");
    Ok(())
}
