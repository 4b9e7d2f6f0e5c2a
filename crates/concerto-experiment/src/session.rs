//! [`Session`]: one experiment's learning state and the one order in which a batch is handled —
//! admission (the per-worker ledger), validation, durability, ingestion, the updates owed by the
//! update-to-data ratio, the publish loop — with one error policy. `concerto train` drives it in a
//! plain loop; the learner service from one thread per experiment. I/O is the caller's, through
//! [`Effects`].

use std::collections::BTreeMap;

use concerto_learner::{Admission, FlatBatch, Learner, Ledger, Pace, PaceStats, Publication};
use concerto_policy::BenchProgress;
use concerto_sac::Policy;
use serde::{Deserialize, Serialize};

use crate::{Aggregate, ResolvedRun, Summary};

/// Env steps one transition can stand for in a worker's claim (an interleaved transition spans
/// two 0.5 ms slots; a supervisor takeover or a classical-only stretch a few more).
pub const MAX_ENV_STEPS_PER_TRANSITION: u64 = 64;
/// Env steps a claim may exceed its transitions' account by (steps before the first and after
/// the last transition of a batch).
pub const ENV_STEPS_SLACK: u64 = 4096;

/// What a bench says of itself with each batch (eq 99's running average and its progress figures).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WorkerReport {
    /// Running average cost over the bench's last 2000 steps; `None` before its first step.
    pub avg_reward: Option<f64>,
    pub env_steps: u64,
    #[serde(default)]
    pub progress: BenchProgress,
    /// Policy version of the bench's latest batch.
    pub policy_version: u64,
}

/// One batch as the session takes it.
#[derive(Debug, Clone, Copy)]
pub struct BatchIn<'a> {
    pub worker: u32,
    pub sequence: u64,
    pub policy_version: u64,
    /// Re-ingested from the write-ahead log at a restore: it was checked against the learner
    /// of its time when first taken (its policy version may be ahead of the restored learner,
    /// which has not replayed up to it yet).
    pub from_log: bool,
    pub flat: FlatBatch<'a>,
    pub report: &'a WorkerReport,
}

/// The answer to a batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Ack {
    pub worker: u32,
    pub sequence: u64,
    /// Transitions of this batch newly stored (0 for a duplicate).
    pub accepted: usize,
    /// (worker, sequence) had been acknowledged before: nothing was stored again.
    pub duplicate: bool,
    /// Transitions of this worker in replay after this batch.
    pub worker_accepted: u64,
    pub latest_version: u64,
    /// The experiment has reached its `max_env_steps` (with this batch, or before it: then
    /// `accepted` is 0 and nothing of the batch was stored). The bench stops.
    pub finished: bool,
}

/// A batch after [`Session::take`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Taken {
    /// Nothing to store (a duplicate, or the experiment is finished): the answer is ready.
    Answered(Ack),
    /// Stored in replay; its owed updates and the publish loop come next.
    Stored {
        worker: u32,
        sequence: u64,
        accepted: usize,
    },
}

/// Runs the updates owed by every running session of `sessions` ([`Learner::train_together`]:
/// agents of one shape step as one group update, each exactly as it would alone). A training
/// failure fails every session of the group (their learners share the failed computation).
pub fn train_together(sessions: &mut [&mut Session]) -> Result<(), SessionError> {
    let _span = tracing::debug_span!("train", experiments = sessions.len()).entered();
    let mut running: Vec<&mut Session> = sessions
        .iter_mut()
        .filter(|s| s.failed.is_none())
        .map(|s| &mut **s)
        .collect();
    let result = {
        let mut learners: Vec<&mut Learner> = running.iter_mut().map(|s| &mut s.learner).collect();
        Learner::train_together(&mut learners)
    };
    match result {
        Ok(()) => Ok(()),
        Err(e) => {
            let mut last = None;
            for s in running {
                last = Some(s.fail(format!("training: {e}")));
            }
            Err(last.unwrap_or_else(|| SessionError::Failed(format!("training: {e}"))))
        }
    }
}

/// The one error policy.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SessionError {
    /// The batch is malformed: nothing of it was stored, the session goes on, a resend of the same
    /// bytes would be refused again.
    #[error("batch {sequence} of worker {worker}: {reason}; nothing of it was stored")]
    Rejected {
        worker: u32,
        sequence: u64,
        reason: String,
    },
    /// The batch could not be made durable ([`Effects::persist`]): nothing stored; retry later.
    #[error("{0}")]
    Unavailable(String),
    /// Training or publication failed: the experiment stops, and every later call says so.
    #[error("experiment failed: {0}")]
    Failed(String),
}

/// The caller's side effects, called in this order for a new batch: `persist` (before anything is
/// stored; the service's write-ahead log), then `publish` for every version the publish loop makes.
pub trait Effects {
    fn persist(&mut self, _batch: &BatchIn<'_>) -> Result<(), String> {
        Ok(())
    }
    fn publish(&mut self, p: &Publication) -> Result<(), String>;
}

/// A read-only view for status answers and metrics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SessionStatus {
    pub updates: u64,
    pub skipped_updates: u64,
    pub policy_version: u64,
    pub replay_size: u64,
    pub accepted: u64,
    pub aggregate: Aggregate,
    pub ledger: Ledger,
    pub reports: BTreeMap<u32, WorkerReport>,
    /// Env steps summed over the workers' latest reports.
    pub env_steps: u64,
    /// `max_env_steps` reached.
    pub finished: bool,
    /// Achieved update-to-data ratio and lag ([`PaceStats`]).
    pub pace: PaceStats,
}

pub struct Session {
    run: ResolvedRun,
    pub(crate) learner: Learner,
    ledger: Ledger,
    reports: BTreeMap<u32, WorkerReport>,
    /// The sum of the reports' env steps, kept as they change (u128: no sum of u64 claims
    /// overflows it), so a batch costs the same whatever the number of workers.
    env_total: u128,
    failed: Option<String>,
}

/// What a checkpoint saves of a session besides its learner.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SessionBook {
    pub ledger: Ledger,
    #[serde(default)]
    pub reports: BTreeMap<u32, WorkerReport>,
}

impl Session {
    /// A fresh session: a new learner for the resolved run.
    pub fn new(run: ResolvedRun) -> Result<Session, SessionError> {
        let c = &run.config;
        let learner = Learner::new(c.learner.clone(), &c.sac, c.rollout.layout())
            .map_err(|e| SessionError::Failed(e.to_string()))?;
        Ok(Session::from_parts(run, learner, SessionBook::default()))
    }

    /// A session around a restored learner and its bookkeeping.
    pub fn from_parts(run: ResolvedRun, learner: Learner, book: SessionBook) -> Session {
        let env_total = book.reports.values().map(|r| u128::from(r.env_steps)).sum();
        Session {
            run,
            learner,
            ledger: book.ledger,
            reports: book.reports,
            env_total,
            failed: None,
        }
    }

    pub fn run(&self) -> &ResolvedRun {
        &self.run
    }

    pub fn learner(&self) -> &Learner {
        &self.learner
    }

    pub fn ledger(&self) -> &Ledger {
        &self.ledger
    }

    pub fn book(&self) -> SessionBook {
        SessionBook {
            ledger: self.ledger.clone(),
            reports: self.reports.clone(),
        }
    }

    pub fn failure(&self) -> Option<&str> {
        self.failed.as_deref()
    }

    /// Env steps summed over the workers' latest reports (each bench counts its own), saturating:
    /// no claim wraps the sum.
    pub fn env_steps(&self) -> u64 {
        u64::try_from(self.env_total).unwrap_or(u64::MAX)
    }

    /// Replace `worker`'s report, keeping the env-step sum.
    fn set_report(&mut self, worker: u32, r: WorkerReport) {
        self.env_total += u128::from(r.env_steps);
        if let Some(old) = self.reports.insert(worker, r) {
            self.env_total -= u128::from(old.env_steps);
        }
    }

    /// Whether the run has reached its `max_env_steps`.
    pub fn finished(&self) -> bool {
        self.run
            .spec
            .max_env_steps
            .is_some_and(|m| self.env_steps() >= m)
    }

    fn fail(&mut self, reason: String) -> SessionError {
        tracing::error!(reason = %reason, "experiment failed");
        self.failed = Some(reason.clone());
        SessionError::Failed(reason)
    }

    fn ensure_running(&self) -> Result<(), SessionError> {
        match &self.failed {
            Some(f) => Err(SessionError::Failed(f.clone())),
            None => Ok(()),
        }
    }

    /// Publish what is owed without a batch: the initial policy of a new session, or after a
    /// restore (with `floor`, the newest version already in the store: versions only grow).
    pub fn publish_pending(
        &mut self,
        floor: u64,
        fx: &mut impl Effects,
    ) -> Result<(), SessionError> {
        self.ensure_running()?;
        self.learner.raise_version_floor(floor);
        self.publish_loop(fx)
    }

    fn publish_loop(&mut self, fx: &mut impl Effects) -> Result<(), SessionError> {
        loop {
            let p = match self.learner.maybe_publish() {
                Ok(Some(p)) => p,
                Ok(None) => return Ok(()),
                Err(e) => return Err(self.fail(format!("publish step: {e}"))),
            };
            if let Err(e) = fx.publish(&p) {
                return Err(self.fail(format!("storing version {}: {e}", p.lineage.version)));
            }
        }
    }

    fn ack(&self, worker: u32, sequence: u64, accepted: usize, duplicate: bool) -> Ack {
        Ack {
            worker,
            sequence,
            accepted,
            duplicate,
            worker_accepted: self.ledger.entry(worker).accepted,
            latest_version: self.learner.version(),
            finished: self.finished(),
        }
    }

    /// Take one batch: the whole of a worker's contribution, in the one order every run uses —
    /// [`Session::take`], the owed updates ([`train_together`] with this session alone),
    /// [`Session::finish`].
    pub fn step(&mut self, b: &BatchIn<'_>, fx: &mut impl Effects) -> Result<Ack, SessionError> {
        let _span = tracing::debug_span!(
            "step",
            worker = b.worker,
            seq = b.sequence,
            n = b.flat.count
        )
        .entered();
        let taken = self.take(b, fx)?;
        // The realtime pace answers at once; its updates run between batches (`train_some`).
        if let Taken::Stored { .. } = taken
            && self.learner.pace() == Pace::Learner
        {
            train_together(&mut [self])?;
        }
        self.finish(taken, fx)
    }

    /// Whether owed updates are waiting (the realtime pace runs them between batches).
    pub fn updates_due(&self) -> bool {
        self.failed.is_none() && self.learner.updates_due()
    }

    /// The realtime pace's work between batches: at most `limit` owed updates, then the publish
    /// loop. Returns the updates attempted.
    pub fn train_some(&mut self, limit: usize, fx: &mut impl Effects) -> Result<u64, SessionError> {
        self.ensure_running()?;
        let n = match self.learner.train_at_most(limit) {
            Ok(n) => n,
            Err(e) => return Err(self.fail(format!("training: {e}"))),
        };
        self.publish_loop(fx)?;
        Ok(n)
    }

    /// The first half of [`Session::step`]: admission (the ledger), validation, durability
    /// ([`Effects::persist`]) and ingestion into replay. The owed updates and the publish loop
    /// are left to [`train_together`] and [`Session::finish`], so that several sessions can
    /// share one group update between the two.
    pub fn take(&mut self, b: &BatchIn<'_>, fx: &mut impl Effects) -> Result<Taken, SessionError> {
        self.ensure_running()?;
        let reject = |reason: &str| SessionError::Rejected {
            worker: b.worker,
            sequence: b.sequence,
            reason: reason.to_string(),
        };
        if b.sequence == 0 {
            return Err(reject("sequence numbers start at 1"));
        }
        if self.ledger.admit(b.worker, b.sequence) == Admission::Duplicate {
            return Ok(Taken::Answered(self.ack(b.worker, b.sequence, 0, true)));
        }
        if self.finished() {
            // Not an error: every worker of a finished experiment is told so on its next ack.
            return Ok(Taken::Answered(self.ack(b.worker, b.sequence, 0, false)));
        }
        if b.flat.count == 0 {
            return Err(reject(
                "count is 0; a batch carries at least one transition",
            ));
        }
        // Versions only grow and each is published before a worker can fly it: a batch from a
        // later one was not flown by any policy of this experiment.
        let latest = self.learner.version();
        if b.policy_version > latest && !b.from_log {
            return Err(reject(&format!(
                "policy_version {} was never published (the latest is {latest})",
                b.policy_version
            )));
        }
        b.flat
            .validate(self.learner.obs_dim(), 4)
            .map_err(|e| reject(&e.to_string()))?;
        fx.persist(b).map_err(SessionError::Unavailable)?;
        let n = match self.learner.ingest_flat(&b.flat) {
            Ok(n) => n,
            Err(e) => return Err(self.fail(format!("ingesting a validated batch: {e}"))),
        };
        self.ledger.record(b.worker, b.sequence, n);
        let mut report = b.report.clone();
        report.env_steps = report
            .env_steps
            .clamp(self.counted(b.worker), self.step_claim_bound(b.worker, n));
        self.set_report(b.worker, report);
        Ok(Taken::Stored {
            worker: b.worker,
            sequence: b.sequence,
            accepted: n,
        })
    }

    /// The last half of [`Session::step`]: the publish loop after a stored batch's updates,
    /// and the answer.
    pub fn finish(&mut self, taken: Taken, fx: &mut impl Effects) -> Result<Ack, SessionError> {
        match taken {
            Taken::Answered(ack) => Ok(ack),
            Taken::Stored {
                worker,
                sequence,
                accepted,
            } => {
                self.publish_loop(fx)?;
                Ok(self.ack(worker, sequence, accepted, false))
            }
        }
    }

    /// The most env steps a worker's report may claim with a batch of `n` transitions: its last
    /// claim plus what `n` transitions can account for ([`MAX_ENV_STEPS_PER_TRANSITION`] each,
    /// and [`ENV_STEPS_SLACK`] for the steps around them). A larger claim is cut to it, so one
    /// batch cannot finish an experiment it did not fly.
    fn step_claim_bound(&self, worker: u32, n: usize) -> u64 {
        self.counted(worker)
            .saturating_add((n as u64).saturating_mul(MAX_ENV_STEPS_PER_TRANSITION))
            .saturating_add(ENV_STEPS_SLACK)
    }

    /// Env steps counted for `worker` so far. A claim never lowers it: a host process that
    /// restarts continues from it (`RegisterResponse.env_steps`), and one that counts from 0
    /// again adds nothing until it passes it.
    pub fn counted(&self, worker: u32) -> u64 {
        self.reports.get(&worker).map_or(0, |r| r.env_steps)
    }

    /// A bench's latest report without a batch (its steps after its last transition).
    pub fn report(&mut self, worker: u32, mut r: WorkerReport) {
        r.env_steps = r.env_steps.max(self.counted(worker));
        self.set_report(worker, r);
    }

    /// Bring `s` (a [`Session::status`] taken earlier) up to date after a batch of `worker`
    /// only: the counters, and that worker's ledger entry and report. Costs the same whatever
    /// the number of workers; `s.aggregate` is left as it was (recompute it from `s.reports`
    /// when it is read: [`Aggregate::of`]).
    pub fn update_status(&self, s: &mut SessionStatus, worker: u32) {
        self.fill_counters(s);
        if let Some(e) = self.ledger.workers.get(&worker) {
            s.ledger.workers.insert(worker, e.clone());
        }
        if let Some(r) = self.reports.get(&worker) {
            s.reports.insert(worker, r.clone());
        }
    }

    pub fn status(&self) -> SessionStatus {
        let mut s = SessionStatus {
            aggregate: Aggregate::of(self.reports.values()),
            ledger: self.ledger.clone(),
            reports: self.reports.clone(),
            ..SessionStatus::default()
        };
        self.fill_counters(&mut s);
        s
    }

    /// The counters of a status (everything but the ledger, the reports and their aggregate).
    fn fill_counters(&self, s: &mut SessionStatus) {
        let sac = self.learner.sac();
        s.updates = sac.num_updates();
        s.skipped_updates = sac.num_skipped();
        s.policy_version = self.learner.version();
        s.replay_size = sac.replay().len() as u64;
        s.accepted = self.learner.accepted();
        s.env_steps = self.env_steps();
        s.finished = self.finished();
        s.pace = self.learner.pace_stats();
    }

    /// SAC's current actor, scored from rest as the baselines are (`steps` steps; 4000 in
    /// summary.json).
    pub fn evaluate(&self, steps: u64) -> Result<Option<f64>, SessionError> {
        let spec = self.learner.sac().actor_spec();
        let policy = Policy::from_weights(spec, &self.learner.sac().actor_weights())
            .map_err(|e| SessionError::Failed(e.to_string()))?;
        let r = &self.run;
        concerto_rollout::evaluate(
            &policy,
            &r.config.rollout,
            &r.condition,
            &r.params,
            &r.realism,
            steps,
        )
        .map(|e| e.avg_reward)
        .map_err(|e| SessionError::Failed(format!("evaluation: {e}")))
    }

    /// summary.json of the run so far.
    pub fn summary(&self, wall_seconds: f64) -> Result<Summary, SessionError> {
        let eval = self.evaluate(4000)?;
        Ok(Summary::new(
            &Aggregate::of(self.reports.values()),
            eval,
            self.learner.sac().num_updates(),
            wall_seconds,
            self.run.spec.seed,
            self.run.condition.name.as_str(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use concerto_plant::NamedCondition;

    use super::*;
    use crate::{Limits, RunSpec};

    struct NoFx;
    impl Effects for NoFx {
        fn publish(&mut self, _: &Publication) -> Result<(), String> {
            Ok(())
        }
    }

    fn session(max_env_steps: Option<u64>) -> Session {
        let mut spec = RunSpec::new(NamedCondition::Hz40Standard);
        spec.max_env_steps = max_env_steps;
        spec.config_toml =
            "[sac]\nlearning_starts = 1000000\nreplay_capacity = 1000\nbatch_size = 16\n".into();
        let run = spec.resolve(&Limits::default()).unwrap();
        Session::new(run).unwrap()
    }

    /// A batch of `n` transitions of `worker`, flown by policy `version`, claiming `env_steps`.
    fn offer(
        s: &mut Session,
        (worker, sequence, version): (u32, u64, u64),
        env_steps: u64,
        n: usize,
    ) -> Result<Ack, SessionError> {
        let od = s.learner().obs_dim();
        let (obs, act, rew, done) = (
            vec![0.1f32; n * od],
            vec![0.0f32; n * 4],
            vec![0.0f32; n],
            vec![false; n],
        );
        let report = WorkerReport {
            env_steps,
            ..WorkerReport::default()
        };
        let b = BatchIn {
            worker,
            sequence,
            policy_version: version,
            from_log: false,
            flat: FlatBatch {
                count: n,
                obs: &obs,
                action: &act,
                reward: &rew,
                next_obs: &obs,
                done: &done,
            },
            report: &report,
        };
        s.step(&b, &mut NoFx)
    }

    fn push(s: &mut Session, worker: u32, sequence: u64, env_steps: u64, n: usize) -> Ack {
        offer(s, (worker, sequence, 0), env_steps, n).unwrap()
    }

    #[test]
    fn one_batch_cannot_claim_more_steps_than_its_transitions_account_for() {
        let mut s = session(Some(450_000));
        let a = push(&mut s, 0, 1, 1_000_000_000_000_000_000, 32);
        let bound = 32 * MAX_ENV_STEPS_PER_TRANSITION + ENV_STEPS_SLACK;
        assert_eq!(s.env_steps(), bound);
        assert!(!a.finished && !s.finished());
        // An honest claim is taken as it is.
        push(&mut s, 1, 1, 100, 32);
        assert_eq!(s.env_steps(), bound + 100);
    }

    #[test]
    fn a_status_updated_per_batch_equals_a_fresh_one() {
        let mut s = session(None);
        let mut snap = s.status();
        for (w, seq) in [(0, 1), (1, 1), (0, 2), (5, 1), (1, 2)] {
            push(&mut s, w, seq, seq * 70, 32);
            s.update_status(&mut snap, w);
        }
        let mut fresh = s.status();
        fresh.aggregate = snap.aggregate.clone();
        assert_eq!(snap, fresh);
        assert_eq!(Aggregate::of(snap.reports.values()), s.status().aggregate);
    }

    #[test]
    fn a_batch_of_a_version_never_published_is_refused() {
        let mut s = session(None);
        let e = offer(&mut s, (0, 1, 999), 2, 1).unwrap_err();
        assert!(e.to_string().contains("never published"), "{e}");
        assert_eq!(s.learner().accepted(), 0, "nothing stored");
    }

    #[test]
    fn a_restarted_host_never_lowers_its_count() {
        let mut s = session(None);
        push(&mut s, 0, 1, 3000, 32);
        assert_eq!(s.counted(0), 3000);
        // A new process under the same id that counts from 0 again adds nothing yet...
        push(&mut s, 0, 2, 128, 32);
        assert_eq!(s.env_steps(), 3000);
        // ...and one that continues from the count (RegisterResponse.env_steps) adds its steps.
        push(&mut s, 0, 3, 3000 + 128, 32);
        assert_eq!(s.env_steps(), 3128);
    }

    #[test]
    fn claims_of_many_workers_saturate_instead_of_wrapping() {
        let mut s = session(Some(450_000));
        s.report(
            0,
            WorkerReport {
                env_steps: 1 << 63,
                ..WorkerReport::default()
            },
        );
        s.report(
            1,
            WorkerReport {
                env_steps: 1 << 63,
                ..WorkerReport::default()
            },
        );
        assert_eq!(s.env_steps(), u64::MAX);
        assert!(s.finished());
    }
}
