//! `concerto worker --out DIR`: the summary.json of a bounded run, with the keys of
//! `concerto train`'s, from this worker's own slots and the learner's latest policy.

use std::path::Path;

use crate::error::{Result, WorkerError};
use concerto_client::LearnerClient;
use concerto_experiment::{Aggregate, RunConfig, Summary, WorkerReport};
use concerto_plant::{BenchRealism, Condition, PlantParams};
use concerto_policy::{ActorSpec, RunMetrics};
use concerto_rollout::evaluate;

/// What one worker flew of one experiment.
pub struct Flown<'a> {
    pub experiment: &'a str,
    pub client: &'a LearnerClient,
    pub spec: &'a ActorSpec,
    pub cfg: &'a RunConfig,
    pub condition: &'a Condition,
    pub params: &'a PlantParams,
    /// The bench this worker flew first (its draw of a bench distribution).
    pub bench: &'a BenchRealism,
    pub metrics: &'a RunMetrics,
    pub wall_seconds: f64,
}

impl Flown<'_> {
    /// `out/summary.json`; the latest policy is scored from rest as `concerto train` scores it.
    pub async fn write_summary(&self, out: &Path) -> Result<()> {
        std::fs::create_dir_all(out).map_err(WorkerError::io("cannot create", out))?;
        let updates = self
            .client
            .experiment(self.experiment)
            .await
            .map_or(0, |s| s.learner_step);
        let eval = match self
            .client
            .fetch_policy(self.experiment, 0, self.spec)
            .await
        {
            Ok((_, p)) => {
                let r = &self.cfg.rollout;
                evaluate(&p, r, self.condition, self.params, self.bench, 4000)?.avg_reward
            }
            Err(_) => None,
        };
        let m = self.metrics;
        let own = WorkerReport {
            avg_reward: m.avg(),
            env_steps: m.env_steps,
            progress: m.progress(),
            policy_version: 0,
        };
        let s = Summary::new(
            &Aggregate::of([&own]),
            eval,
            updates,
            self.wall_seconds,
            self.cfg.sac.seed,
            self.condition.name.as_str(),
        );
        let path = out.join("summary.json");
        std::fs::write(&path, serde_json::to_vec_pretty(&s)?)
            .map_err(WorkerError::io("cannot write", &path))?;
        Ok(())
    }
}
