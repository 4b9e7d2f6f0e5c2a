//! `concerto.v1.ExperimentService`: create an experiment from a spec, read its status, list every
//! experiment, and tell a farm worker which experiment to fly.

use std::sync::Arc;

use concerto_proto::v1;
use concerto_proto::v1::experiment_service_server::ExperimentService;
use tonic::{Request, Response, Status};

use super::registry::{Registry, Row};

pub struct Experiments(pub Arc<Registry>);

fn nan(v: Option<f64>) -> f64 {
    v.unwrap_or(f64::NAN)
}

#[tonic::async_trait]
impl ExperimentService for Experiments {
    #[tracing::instrument(skip_all)]
    async fn create_experiment(
        &self,
        r: Request<v1::CreateExperimentRequest>,
    ) -> Result<Response<v1::CreateExperimentResponse>, Status> {
        let req = r.into_inner();
        let spec = req
            .spec
            .as_ref()
            .ok_or_else(|| Status::invalid_argument("spec is missing"))?;
        let spec = concerto_wire::from_proto(spec)
            .map_err(|e| Status::invalid_argument(format!("invalid spec: {e}")))?;
        let id = (!req.experiment_id.is_empty()).then_some(req.experiment_id);
        let experiment_id = self.0.create(spec, id).await?;
        Ok(Response::new(v1::CreateExperimentResponse {
            experiment_id,
        }))
    }

    #[tracing::instrument(skip_all)]
    async fn get_experiment(
        &self,
        r: Request<v1::GetExperimentRequest>,
    ) -> Result<Response<v1::ExperimentStatus>, Status> {
        let exp = self.0.get(&r.get_ref().experiment_id)?;
        let s = exp.status();
        let ids = exp.identities();
        let now = std::time::Instant::now();
        let workers = s
            .ledger
            .workers
            .iter()
            .map(|(&w, e)| {
                let rep = s.reports.get(&w).cloned().unwrap_or_default();
                v1::WorkerStatus {
                    worker_id: w,
                    last_sequence: e.last_sequence,
                    accepted_transitions: e.accepted,
                    avg_reward: nan(rep.avg_reward),
                    policy_version: rep.policy_version,
                    worker_name: ids.name_of(w).unwrap_or_default().to_string(),
                    live: ids.live(w, now),
                }
            })
            .collect();
        drop(ids);
        Ok(Response::new(v1::ExperimentStatus {
            experiment_id: exp.id.clone(),
            spec: Some(concerto_wire::to_proto(&exp.run.spec)),
            learner_step: s.updates,
            policy_version: s.policy_version,
            replay_size: s.replay_size,
            transitions_accepted: s.accepted,
            best_avg_reward: nan(s.aggregate.best_avg_reward),
            current_avg_reward: nan(s.aggregate.current_avg_reward),
            updates: s.updates,
            workers,
            run_config_json: exp.run_config_json.clone(),
            env_steps: s.env_steps,
            state: if s.finished { "finished" } else { "running" }.into(),
            pace: pace_name(&exp).into(),
            achieved_updates_per_transition: s.pace.achieved_updates_per_transition,
            lag_transitions: s.pace.lag_transitions,
            updates_per_second: exp.updates_per_second(),
            forgone_updates: s.pace.forgone_updates,
        }))
    }
    #[tracing::instrument(skip_all)]
    async fn list_experiments(
        &self,
        _r: Request<v1::ListExperimentsRequest>,
    ) -> Result<Response<v1::ListExperimentsResponse>, Status> {
        let now = std::time::Instant::now();
        let experiments = self
            .0
            .rows()?
            .into_iter()
            .map(|row| match row {
                Row::Live(e) => {
                    let s = e.status();
                    let live = {
                        let ids = e.identities();
                        s.ledger
                            .workers
                            .keys()
                            .filter(|&&w| ids.live(w, now))
                            .count()
                    };
                    v1::ExperimentRow {
                        experiment_id: e.id.clone(),
                        spec: Some(concerto_wire::row_proto(&e.run.spec)),
                        state: if s.finished { "finished" } else { "running" }.into(),
                        env_steps: s.env_steps,
                        best_avg_reward: nan(s.aggregate.best_avg_reward),
                        pid_1000hz_cost: nan(e.pid_1000hz),
                        policy_version: s.policy_version,
                        live_workers: live as u32,
                        reason: String::new(),
                        achieved_updates_per_transition: s.pace.achieved_updates_per_transition,
                        updates_per_second: e.updates_per_second(),
                        pace: pace_name(&e).into(),
                    }
                }
                Row::Failed {
                    id,
                    spec,
                    reason,
                    damaged,
                } => v1::ExperimentRow {
                    experiment_id: id,
                    spec: spec.as_deref().map(concerto_wire::row_proto),
                    state: if damaged { "damaged" } else { "failed" }.into(),
                    best_avg_reward: f64::NAN,
                    pid_1000hz_cost: f64::NAN,
                    reason,
                    ..Default::default()
                },
                Row::Restoring(id) => v1::ExperimentRow {
                    experiment_id: id,
                    state: "restoring".into(),
                    best_avg_reward: f64::NAN,
                    pid_1000hz_cost: f64::NAN,
                    ..Default::default()
                },
            })
            .collect();
        Ok(Response::new(v1::ListExperimentsResponse {
            experiments,
            max_experiments: self.0.opts.max_experiments as u32,
        }))
    }

    #[tracing::instrument(skip_all)]
    async fn assign_worker(
        &self,
        _r: Request<v1::AssignWorkerRequest>,
    ) -> Result<Response<v1::AssignWorkerResponse>, Status> {
        let chosen = self.0.assign()?;
        let rows = self.0.rows()?;
        // An experiment still being restored may have work left: the farm is not finished.
        let farm_finished = chosen.is_none()
            && !rows.iter().any(|r| matches!(r, Row::Restoring(_)))
            && rows
                .iter()
                .any(|r| matches!(r, Row::Live(e) if e.status().finished));
        Ok(Response::new(v1::AssignWorkerResponse {
            experiment_id: chosen.map(|e| e.id.clone()).unwrap_or_default(),
            farm_finished,
        }))
    }
}

fn pace_name(e: &super::core::Experiment) -> &'static str {
    match e.run.config.learner.pace {
        concerto_learner::Pace::Learner => "learner",
        concerto_learner::Pace::Realtime => "realtime",
    }
}
