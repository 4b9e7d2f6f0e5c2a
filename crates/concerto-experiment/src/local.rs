//! The benches of an embedded run (`concerto train`), flown in the process that learns: the bench
//! loop of Algorithm 1 without a network. Env step k is flown by bench k mod N; each transition it
//! completes is its own batch (the learner trains after each, as the paper's loop does), taken in
//! two halves around the owed updates ([`LocalBenches::take_next`], then `train_together`, then
//! [`LocalBenches::finish_taken`]) so that the experiments of a matrix share one group update.
//! New versions reach every bench between steps ([`LocalBenches::hand_out`]). Pure: the run
//! directory (store, metrics.csv, terminations) is the shell's.

use concerto_learner::{FlatBatch, Publication};
use concerto_policy::{PolicyError, RunMetrics, Transition};
use concerto_rollout::{RolloutError, Worker};
use concerto_sac::{ActorSpec, Policy};

use crate::{
    BatchIn, Effects, MetricsRow, ResolvedRun, Session, SessionError, Taken, WorkerReport, paper,
};

/// One bench: the simulated worker, its eq 99 figures and its batch sequence.
struct Bench {
    worker: Worker,
    metrics: RunMetrics,
    sequence: u64,
}

impl Bench {
    fn report(&self) -> WorkerReport {
        WorkerReport {
            avg_reward: self.metrics.avg(),
            env_steps: self.metrics.env_steps,
            progress: self.metrics.progress(),
            policy_version: self.worker.policy_version().unwrap_or(0),
        }
    }
}

/// What one env step did besides its transitions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Flown {
    /// The bench that flew it.
    pub bench: u32,
    /// A tracking error passed 90°: the bench was reset.
    pub terminated: bool,
    /// The bench drew its next bench of the distribution (`BenchPlan`).
    pub redrawn: bool,
}

/// The N benches of one embedded experiment.
pub struct LocalBenches {
    spec: ActorSpec,
    benches: Vec<Bench>,
    /// The transitions of this step not yet taken (last first), and the bench that made them.
    pending: Vec<Transition>,
    pending_bench: u32,
    /// The batch taken by [`LocalBenches::take_next`], finished by [`LocalBenches::finish_taken`].
    taken: Option<Taken>,
}

impl LocalBenches {
    /// `workers` benches of `run`, bench i flying `run.bench_plan(i)`; `spec` is the session's actor.
    pub fn new(run: &ResolvedRun, spec: ActorSpec, workers: u32) -> Result<Self, RolloutError> {
        let c = &run.config;
        let target = paper::pid_rl_value(run.condition.name);
        let benches = (0..workers)
            .map(|id| {
                Worker::new(
                    id,
                    &c.rollout,
                    &run.condition,
                    &run.params,
                    &run.bench_plan(u64::from(id)),
                    c.sac.seed,
                )
                .map(|worker| Bench {
                    worker,
                    metrics: RunMetrics::new(target),
                    sequence: 0,
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(LocalBenches {
            spec,
            benches,
            pending: Vec::new(),
            pending_bench: 0,
            taken: None,
        })
    }

    /// The simulated workers, by id.
    pub fn workers(&self) -> impl Iterator<Item = &Worker> {
        self.benches.iter().map(|b| &b.worker)
    }

    /// Every version in `published` to every bench, in order.
    pub fn hand_out(&mut self, published: &[Publication]) -> Result<(), PolicyError> {
        for p in published {
            for b in self.benches.iter_mut() {
                b.worker.set_policy(
                    Policy::from_weights(&self.spec, &p.weights)?,
                    p.lineage.version,
                );
            }
        }
        Ok(())
    }

    /// Env step `step` (0-based): the bench whose turn it is flies one 0.5 ms step; its
    /// transitions wait for [`LocalBenches::take_next`].
    pub fn fly(&mut self, step: u64) -> Result<Flown, RolloutError> {
        let id = (step % self.benches.len() as u64) as u32;
        let b = &mut self.benches[id as usize];
        let report = b.worker.step(&mut self.pending)?;
        b.metrics
            .record(report.cost, &report.errors, report.terminated);
        self.pending.reverse();
        self.pending_bench = id;
        Ok(Flown {
            bench: id,
            terminated: report.terminated,
            redrawn: report.redrawn,
        })
    }

    /// Takes the next pending transition into `session` as its own batch: `false` if none is left.
    pub fn take_next(
        &mut self,
        session: &mut Session,
        fx: &mut impl Effects,
    ) -> Result<bool, SessionError> {
        let Some(t) = self.pending.pop() else {
            return Ok(false);
        };
        let id = self.pending_bench;
        let b = &mut self.benches[id as usize];
        b.sequence += 1;
        let wr = WorkerReport {
            policy_version: t.policy_version,
            ..b.report()
        };
        let batch = BatchIn {
            worker: id,
            sequence: b.sequence,
            policy_version: t.policy_version,
            from_log: false,
            flat: FlatBatch {
                count: 1,
                obs: &t.obs,
                action: &t.action,
                reward: std::slice::from_ref(&t.reward),
                next_obs: &t.next_obs,
                done: std::slice::from_ref(&t.done),
            },
            report: &wr,
        };
        self.taken = Some(session.take(&batch, fx)?);
        Ok(true)
    }

    /// After the owed updates of a taken batch: its publish loop (the shell then hands the new
    /// versions out).
    pub fn finish_taken(
        &mut self,
        session: &mut Session,
        fx: &mut impl Effects,
    ) -> Result<(), SessionError> {
        if let Some(taken) = self.taken.take() {
            session.finish(taken, fx)?;
        }
        Ok(())
    }

    /// Every bench's report to `session` (its status then aggregates them).
    pub fn report_all(&self, session: &mut Session) {
        for (i, b) in self.benches.iter().enumerate() {
            session.report(i as u32, b.report());
        }
    }

    /// metrics.csv's row after env step `step` (0-based): the reports brought up to date, the
    /// wings' mean |E| since the last row averaged over the benches.
    pub fn row(&mut self, step: u64, session: &mut Session) -> MetricsRow {
        self.report_all(session);
        let workers = self.benches.len() as f64;
        let mut errors = [0.0; 4];
        for b in self.benches.iter_mut() {
            for (sum, wing) in errors.iter_mut().zip(b.metrics.take_row_errors()) {
                *sum += wing / workers;
            }
        }
        let st = session.status();
        let agg = &st.aggregate;
        let s = session.learner().last_stats();
        MetricsRow {
            step: step + 1,
            avg_reward: agg.current_avg_reward.unwrap_or(f64::NAN),
            mean_abs_error_deg_1: errors[0],
            mean_abs_error_deg_2: errors[1],
            mean_abs_error_deg_3: errors[2],
            mean_abs_error_deg_4: errors[3],
            terminations: agg.terminations,
            critic_loss: s.map(|s| s.critic_loss),
            actor_loss: s.map(|s| s.actor_loss),
            alpha: session.learner().sac().alpha(),
            updates: st.updates,
            policy_version: st.policy_version,
            skipped_updates: st.skipped_updates,
            supervisor_overrides: self.benches.iter().map(|b| b.worker.overrides()).sum(),
        }
    }
}
