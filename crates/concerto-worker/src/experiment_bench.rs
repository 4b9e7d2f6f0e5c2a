//! The bench a worker flies for an experiment: built from the spec the learner sent at
//! registration, resolved here exactly as the learner resolved it, so that a worker never needs
//! the experiment's files.

use std::path::Path;

use crate::error::{Result, WorkerError};
use concerto_client::Registration;
use concerto_experiment::{ResolvedRun, RunConfig};
use concerto_plant::{BenchPlan, NamedCondition};
use concerto_rollout::Worker;

/// An experiment's bench, ready to fly.
pub struct Bench {
    pub run: ResolvedRun,
    pub cfg: RunConfig,
    /// This worker's draw of the experiment's bench distribution (or its one bench).
    pub plan: BenchPlan,
    pub worker: Worker,
}

impl Bench {
    /// `params`: `--params`, a plant file flown instead of the experiment's on purpose;
    /// `condition`: `--condition`, checked against the experiment's.
    pub fn for_registration(
        reg: &Registration,
        experiment: &str,
        params: Option<&Path>,
        condition: Option<NamedCondition>,
    ) -> Result<Bench> {
        let sent = reg.spec.as_ref().ok_or_else(|| {
            WorkerError::Spec("the learner sent none (is it older than this worker?)".into())
        })?;
        let mut run_spec =
            concerto_wire::from_proto(sent).map_err(|e| WorkerError::Spec(e.to_string()))?;
        if let Some(p) = params {
            run_spec.plant_toml =
                std::fs::read_to_string(p).map_err(WorkerError::io("cannot read", p))?;
        }
        let run = run_spec
            .resolve(&concerto_experiment::Limits {
                max_replay_bytes: u64::MAX, // the learner's replay, not ours
                ..Default::default()
            })
            .map_err(|e| match params {
                Some(p) if e.field.starts_with("plant_toml") => {
                    WorkerError::Invalid(format!("{}: {e}", p.display()))
                }
                _ => WorkerError::Spec(e.to_string()),
            })?;
        // The worker's own draw when the experiment has a bench distribution (keyed by the
        // durable worker id, so a restarted worker flies the same bench).
        let plan = run.bench_plan(u64::from(reg.worker_id));
        if run.benches.is_some() {
            tracing::info!(worker = reg.worker_id, bench = ?plan.first(), "flying this worker's draw of the experiment's bench distribution");
        }
        if let Some(c) = condition
            && c != run.spec.condition
        {
            return Err(WorkerError::Invalid(format!(
                "--condition {c}, but experiment `{experiment}` trains on `{}`",
                run.spec.condition
            )));
        }
        let cfg: RunConfig = serde_json::from_str(&reg.run_config_json)
            .map_err(|e| WorkerError::Spec(format!("its run configuration does not read: {e}")))?;
        let worker = Worker::new(
            reg.worker_id,
            &cfg.rollout,
            &run.condition,
            &run.params,
            &plan,
            cfg.sac.seed,
        )?;
        let obs_dim = cfg.rollout.layout().obs_dim();
        if obs_dim != reg.obs_dim {
            return Err(WorkerError::Invalid(format!(
                "observation size {obs_dim} differs from the learner's {}",
                reg.obs_dim
            )));
        }
        Ok(Bench {
            run,
            cfg,
            plan,
            worker,
        })
    }
}
