//! `concerto experiment create|status`: a thin client of the experiment service.

use anyhow::Result;
use clap::{Args, Subcommand};
use concerto_proto::v1;

use crate::args::{ConnectArgs, SpecArgs};

#[derive(Subcommand, Debug)]
pub enum ExperimentCommand {
    /// Create an experiment on a learner; prints its id.
    Create(CreateArgs),
    /// Print an experiment's status (learner step, versions, replay, rewards) as JSON.
    Status(StatusArgs),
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
                let spec = super::spec_proto::to_proto(&run.spec);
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
        }
        Ok(())
    })
}
