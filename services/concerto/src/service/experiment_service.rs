//! `concerto.v1.ExperimentService`: create an experiment from a spec, read its status.

use std::sync::Arc;

use concerto_proto::v1;
use concerto_proto::v1::experiment_service_server::ExperimentService;
use tonic::{Request, Response, Status};

use super::registry::Registry;
use super::spec_proto;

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
        let spec = spec_proto::from_proto(spec)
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
            spec: Some(spec_proto::to_proto(&exp.run.spec)),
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
        }))
    }
}
