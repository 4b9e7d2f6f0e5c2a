//! `concerto experiment create|status|list|apply`: a thin client of the experiment service.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use concerto_proto::v1;

use crate::args::{ConnectArgs, SpecArgs};

#[derive(Subcommand, Debug)]
pub enum ExperimentCommand {
    /// Create an experiment on a learner; prints its id.
    Create(Box<CreateArgs>),
    /// Print an experiment's status (learner step, versions, replay, rewards) as JSON.
    Status(StatusArgs),
    /// One row per experiment: condition, seed, env steps, best average cost, improvement over the
    /// 1000 Hz PID, policy version, live workers, state.
    List(ListArgs),
    /// Create every experiment a farm file lists (entries and matrices; docs/deploy.md). The same
    /// file again changes nothing; an entry whose spec changed is refused.
    Apply(ApplyArgs),
}

#[derive(Args, Debug)]
pub struct ListArgs {
    #[command(flatten)]
    pub connect: ConnectArgs,
    /// Print the rows as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct ApplyArgs {
    #[command(flatten)]
    pub connect: ConnectArgs,
    /// The farm file (TOML), e.g. deploy/farms/table3.toml.
    pub farm: PathBuf,
}

/// A row as JSON (NaN as null).
fn row_json(r: &v1::ExperimentRow) -> serde_json::Value {
    let spec = r.spec.clone().unwrap_or_default();
    serde_json::json!({
        "experiment_id": r.experiment_id,
        "condition": spec.condition,
        "seed": spec.seed,
        "preset": spec.preset,
        "controller": spec.controller,
        "state": r.state,
        "env_steps": r.env_steps,
        "max_env_steps": spec.max_env_steps,
        "best_avg_reward": nan_none(r.best_avg_reward),
        "pid_1000hz_cost": nan_none(r.pid_1000hz_cost),
        "improvement_over_pid_1000hz": improvement_over_pid(r),
        "policy_version": r.policy_version,
        "live_workers": r.live_workers,
        "pace": r.pace,
        "achieved_updates_per_transition": r.achieved_updates_per_transition,
        "updates_per_second": r.updates_per_second,
        "reason": (!r.reason.is_empty()).then_some(&r.reason),
    })
}

/// 1 − best / PID (Table 3's "improvement"), if both are known.
fn improvement_over_pid(r: &v1::ExperimentRow) -> Option<f64> {
    if r.best_avg_reward.is_finite() && r.pid_1000hz_cost.is_finite() {
        concerto_experiment::improvement(r.best_avg_reward, r.pid_1000hz_cost)
    } else {
        None
    }
}

fn print_rows(rows: &[v1::ExperimentRow]) {
    println!(
        "{:<32} {:<17} {:>4} {:>9} {:>9} {:>8} {:>7} {:>4} {:>6} {:>8}  state",
        "experiment",
        "condition",
        "seed",
        "env steps",
        "best",
        "vs PID",
        "version",
        "live",
        "UTD",
        "upd/s"
    );
    for r in rows {
        let spec = r.spec.clone().unwrap_or_default();
        let best = nan_none(r.best_avg_reward).map_or("-".into(), |b| format!("{b:.4}"));
        let imp = improvement_over_pid(r).map_or("-".into(), |i| format!("{:.1} %", 100.0 * i));
        let state = if r.reason.is_empty() {
            r.state.clone()
        } else {
            format!("{}: {}", r.state, r.reason)
        };
        // The achieved update-to-data ratio (a realtime learner's may fall below its spec's).
        let utd = format!("{:.2}", r.achieved_updates_per_transition);
        println!(
            "{:<32} {:<17} {:>4} {:>9} {:>9} {:>8} {:>7} {:>4} {:>6} {:>8.0}  {}",
            r.experiment_id,
            spec.condition,
            spec.seed,
            r.env_steps,
            best,
            imp,
            r.policy_version,
            r.live_workers,
            utd,
            r.updates_per_second,
            state
        );
    }
}

#[derive(Args, Debug)]
pub struct CreateArgs {
    #[command(flatten)]
    pub connect: ConnectArgs,
    /// What to train: the flags of `concerto train` (files are sent to the learner as text).
    #[command(flatten)]
    pub spec: SpecArgs,
    /// Experiment id (default: the learner picks one).
    #[arg(long)]
    pub id: Option<String>,
    /// Env steps (summed over its workers) after which the experiment is finished: the learner
    /// writes its summary.json and lineage.json, takes no more batches and tells its workers
    /// (the paper trains 450,000). Default: no end.
    #[arg(long)]
    pub max_env_steps: Option<u64>,
}

#[derive(Args, Debug)]
pub struct StatusArgs {
    #[command(flatten)]
    pub connect: ConnectArgs,
    #[arg(long)]
    pub id: String,
}

async fn client(c: &ConnectArgs) -> Result<concerto_client::LearnerClient> {
    Ok(c.connector()?.connect().await?)
}

fn nan_none(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

pub fn status_json(s: &v1::ExperimentStatus) -> serde_json::Value {
    serde_json::json!({
        "experiment_id": s.experiment_id,
        "state": s.state,
        "env_steps": s.env_steps,
        "learner_step": s.learner_step,
        "updates": s.updates,
        "policy_version": s.policy_version,
        "replay_size": s.replay_size,
        "transitions_accepted": s.transitions_accepted,
        "best_avg_reward": nan_none(s.best_avg_reward),
        "current_avg_reward": nan_none(s.current_avg_reward),
        "pace": s.pace,
        "achieved_updates_per_transition": s.achieved_updates_per_transition,
        "lag_transitions": s.lag_transitions,
        "updates_per_second": s.updates_per_second,
        "forgone_updates": s.forgone_updates,
        "workers": s.workers.iter().map(|w| serde_json::json!({
            "worker_id": w.worker_id, "last_sequence": w.last_sequence, "accepted_transitions": w.accepted_transitions,
            "avg_reward": nan_none(w.avg_reward), "policy_version": w.policy_version,
            "worker_name": (!w.worker_name.is_empty()).then_some(&w.worker_name), "live": w.live,
        })).collect::<Vec<_>>(),
    })
}

pub fn run(c: ExperimentCommand) -> Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        match c {
            ExperimentCommand::Create(a) => {
                // Checked here first, so that a mistake is named in the words of the command line.
                let limits = concerto_experiment::Limits {
                    max_replay_bytes: u64::MAX, // the learner's own budget decides
                    ..Default::default()
                };
                let mut spec = a.spec.to_spec()?;
                spec.max_env_steps = a.max_env_steps;
                // The spec's own checks, named in the words of the flags (SpecArgs::resolve)...
                a.spec.resolve(&limits)?;
                // ...and the one the flags above add.
                let run = spec.resolve(&limits).map_err(|e| anyhow::anyhow!("{e}"))?;
                let spec = concerto_wire::to_proto(&run.spec);
                let r = client(&a.connect)
                    .await?
                    .experiment_service()
                    .create_experiment(v1::CreateExperimentRequest {
                        spec: Some(spec),
                        experiment_id: a.id.clone().unwrap_or_default(),
                    })
                    .await
                    .map_err(|s| anyhow::anyhow!("{:?}: {}", s.code(), s.message()))?;
                println!("{}", r.into_inner().experiment_id);
            }
            ExperimentCommand::Status(a) => {
                let r = client(&a.connect).await?.experiment(&a.id).await?;
                println!("{}", serde_json::to_string_pretty(&status_json(&r))?);
            }
            ExperimentCommand::List(a) => {
                let rows = client(&a.connect).await?.experiments().await?;
                if a.json {
                    let v: Vec<_> = rows.iter().map(row_json).collect();
                    println!("{}", serde_json::to_string_pretty(&v)?);
                } else {
                    print_rows(&rows);
                }
            }
            ExperimentCommand::Apply(a) => apply(&a).await?,
        }
        Ok(())
    })
}

/// `experiment apply`: every entry of the farm file, resolved here first (errors name the entry
/// and the field), then created; one line per entry, an error at the end if any was refused.
async fn apply(a: &ApplyArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.farm)
        .with_context(|| format!("cannot read {}", a.farm.display()))?;
    let entries = concerto_experiment::parse_farm(&text)
        .map_err(|e| anyhow::anyhow!("{}: {e}", a.farm.display()))?;
    let limits = concerto_experiment::Limits {
        max_replay_bytes: u64::MAX, // the learner's own budget decides
        ..Default::default()
    };
    for e in &entries {
        e.spec
            .resolve(&limits)
            .map_err(|err| anyhow::anyhow!("{}: experiment `{}`: {err}", a.farm.display(), e.id))?;
    }
    let c = client(&a.connect).await?;
    let listed = c
        .experiment_service()
        .list_experiments(v1::ListExperimentsRequest {})
        .await?
        .into_inner();
    let held: std::collections::BTreeSet<String> = listed
        .experiments
        .into_iter()
        .map(|r| r.experiment_id)
        .collect();
    // The learner's bound, checked before anything is created (concerto-farm's rule).
    let plan = concerto_farm::plan_apply(
        entries.iter().map(|e| e.id.as_str()),
        &held,
        listed.max_experiments as usize,
    )
    .map_err(|e| anyhow::anyhow!("{}: {e}", a.farm.display()))?;
    let (mut created, mut same, mut refused) = (0, 0, 0);
    for e in &entries {
        let r = c
            .experiment_service()
            .create_experiment(v1::CreateExperimentRequest {
                spec: Some(concerto_wire::to_proto(&e.spec)),
                experiment_id: e.id.clone(),
            })
            .await;
        match r {
            Ok(_) if plan.existing.contains(&e.id) => {
                same += 1;
                println!("{:<32} unchanged", e.id);
            }
            Ok(_) => {
                created += 1;
                println!("{:<32} created", e.id);
            }
            Err(s) => {
                refused += 1;
                println!("{:<32} refused: {:?}: {}", e.id, s.code(), s.message());
            }
        }
    }
    println!("{created} created, {same} unchanged, {refused} refused");
    anyhow::ensure!(
        refused == 0,
        "{refused} of {} experiments were refused (an existing id with another spec is ALREADY_EXISTS: give the entry a new id)",
        entries.len()
    );
    Ok(())
}
