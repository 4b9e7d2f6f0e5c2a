//! One experiment of an embedded run: its [`Session`], its benches and its run directory
//! (metrics.csv, policies, summary.json, config.json, experiment.json, terminations.csv, and with
//! `--realism` benches.json). An env step is split in two halves around the owed updates
//! ([`Embedded::take_step`], then `train_together`, then [`Embedded::finish_step`]) so that the
//! experiments of a matrix can share one group update; alone, the halves are `Session::step`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use concerto_experiment::{
    BatchIn, Effects, MetricsRow, ResolvedRun, Session, Summary, Taken, WorkerReport, paper,
};
use concerto_learner::{FlatBatch, Publication};
use concerto_policy::{RunMetrics, Transition};
use concerto_rollout::Worker;
use concerto_sac::{ActorSpec, Policy};
use concerto_store::PolicyStore;

use super::metrics_csv;

/// metrics.csv gets one row every this many env steps.
pub const ROW_EVERY: u64 = 1000;

/// The embedded side of a step: the policy store, and the new versions for the benches.
struct TrainEffects<'a> {
    store: &'a PolicyStore,
    published: &'a mut Vec<Publication>,
}

impl Effects for TrainEffects<'_> {
    fn publish(&mut self, p: &Publication) -> Result<(), String> {
        self.store
            .put(p.lineage.version, &p.lineage, &p.weights)
            .map_err(|e| e.to_string())?;
        self.published.push(p.clone());
        Ok(())
    }
}

/// One bench of the embedded run: the simulated worker and its eq 99 figures.
struct Bench {
    worker: Worker,
    metrics: RunMetrics,
    sequence: u64,
}

impl Bench {
    fn report(&self, policy_version: u64) -> WorkerReport {
        WorkerReport {
            avg_reward: self.metrics.avg(),
            env_steps: self.metrics.env_steps,
            progress: self.metrics.progress(),
            policy_version,
        }
    }
}

/// One experiment of `concerto train` and its run directory.
pub struct Embedded {
    pub out: PathBuf,
    session: Session,
    store: PolicyStore,
    spec: ActorSpec,
    benches: Vec<Bench>,
    published: Vec<Publication>,
    csv: csv::Writer<File>,
    term_log: BufWriter<File>,
    /// The transitions of this step not yet taken, and the bench that made them.
    pending: Vec<Transition>,
    pending_bench: u32,
    /// The batch taken by [`Embedded::take_step`], finished by [`Embedded::finish_step`].
    taken: Option<Taken>,
    /// benches.json's entries (with `--realism`).
    drawn: Option<Vec<Drawn>>,
}

/// One entry of benches.json: worker `worker` flies `realism` from its env step `from_step` on.
#[derive(serde::Serialize)]
struct Drawn {
    worker: u32,
    from_step: u64,
    realism: concerto_plant::BenchRealism,
}

impl Drawn {
    fn of(w: &Worker) -> Drawn {
        let (realism, from_step) = w.bench();
        Drawn {
            worker: w.id(),
            from_step,
            realism: realism.clone(),
        }
    }
}

fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    std::fs::write(path, serde_json::to_vec_pretty(value)?)
        .with_context(|| format!("cannot write {}", path.display()))
}

impl Embedded {
    /// Creates the run directory `out` and the experiment (`workers` benches).
    pub fn open(run: ResolvedRun, out: &Path, workers: u32) -> Result<Embedded> {
        // The source is read before anything is written: a bad one leaves no run directory.
        let warm = run
            .spec
            .warm_start
            .as_ref()
            .map(crate::warm::read)
            .transpose()?;
        let mut session = Session::new(run.clone(), &concerto_sac::cpu_device())?;
        if let Some(w) = warm {
            let from = w.from.clone();
            session
                .warm_start(&w.spec, &w.weights, w.from)
                .with_context(|| format!("warm start from {from}"))?;
        }
        std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
        write_json(&out.join("config.json"), &run.config)?;
        write_json(&out.join("experiment.json"), &run.spec)?;
        let store_dir = out.join("policies");
        if store_dir.exists() {
            std::fs::remove_dir_all(&store_dir)
                .with_context(|| format!("cannot clear {}", store_dir.display()))?;
        }
        let store = PolicyStore::open(&store_dir)?;
        let spec = session.learner().sac().actor_spec().clone();
        store.set_info("actor_spec", &spec)?;
        store.set_info("run_config", &run.config)?;
        store.set_info("run_spec", &run.spec)?;
        let target = paper::pid_rl_value(run.condition.name);
        let benches = (0..workers)
            .map(|id| {
                let c = &run.config;
                // Each bench is its own draw when the spec has a distribution (`--realism`).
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
        // Which bench each worker flies (its draws of the --realism distribution), from which of
        // its own env steps on; rewritten when a worker redraws.
        let drawn = run.benches.as_ref().map(|_| {
            benches
                .iter()
                .map(|b| Drawn::of(&b.worker))
                .collect::<Vec<_>>()
        });
        let csv = metrics_csv::create(&out.join("metrics.csv"))?;
        let mut term_log = BufWriter::new(File::create(out.join("terminations.csv"))?);
        writeln!(term_log, "env_step,worker")?;
        let mut x = Embedded {
            out: out.to_path_buf(),
            session,
            store,
            spec,
            benches,
            published: Vec::new(),
            csv,
            term_log,
            pending: Vec::new(),
            pending_bench: 0,
            taken: None,
            drawn,
        };
        x.write_benches()?;
        let mut fx = TrainEffects {
            store: &x.store,
            published: &mut x.published,
        };
        x.session.publish_pending(0, &mut fx)?;
        x.hand_out()?;
        Ok(x)
    }

    fn write_benches(&self) -> Result<()> {
        match &self.drawn {
            Some(d) => write_json(&self.out.join("benches.json"), d),
            None => Ok(()),
        }
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    pub fn session_mut(&mut self) -> &mut Session {
        &mut self.session
    }

    /// Every new version to every bench.
    fn hand_out(&mut self) -> Result<()> {
        for p in self.published.drain(..) {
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
    /// transitions wait in `pending` for [`Embedded::take_next`].
    pub fn fly(&mut self, step: u64) -> Result<()> {
        let id = (step % self.benches.len() as u64) as u32;
        let b = &mut self.benches[id as usize];
        let report = b.worker.step(&mut self.pending)?;
        b.metrics
            .record(report.cost, &report.errors, report.terminated);
        if report.terminated {
            writeln!(self.term_log, "{},{}", step + 1, id)?;
        }
        if report.redrawn
            && let Some(d) = self.drawn.as_mut()
        {
            d.push(Drawn::of(&b.worker));
            self.write_benches()?;
        }
        self.pending.reverse();
        self.pending_bench = id;
        Ok(())
    }

    /// Takes the next pending transition as its own batch (the learner trains after each, as
    /// Algorithm 1 does): `false` if none is left.
    pub fn take_next(&mut self) -> Result<bool> {
        let Some(t) = self.pending.pop() else {
            return Ok(false);
        };
        let id = self.pending_bench;
        let b = &mut self.benches[id as usize];
        b.sequence += 1;
        let wr = b.report(t.policy_version);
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
        let mut fx = TrainEffects {
            store: &self.store,
            published: &mut self.published,
        };
        self.taken = Some(self.session.take(&batch, &mut fx)?);
        Ok(true)
    }

    /// After the owed updates of a taken batch: the publish loop, new versions to the benches.
    pub fn finish_taken(&mut self) -> Result<()> {
        if let Some(taken) = self.taken.take() {
            let mut fx = TrainEffects {
                store: &self.store,
                published: &mut self.published,
            };
            self.session.finish(taken, &mut fx)?;
            self.hand_out()?;
        }
        Ok(())
    }

    /// A metrics.csv row after env step `step` (0-based) if one is due.
    pub fn maybe_row(&mut self, step: u64) -> Result<()> {
        if !(step + 1).is_multiple_of(ROW_EVERY) {
            return Ok(());
        }
        let workers = self.benches.len() as f64;
        let mut errors = [0.0; 4];
        for (i, b) in self.benches.iter_mut().enumerate() {
            let v = b.worker.policy_version().unwrap_or(0);
            self.session.report(i as u32, b.report(v));
            let e = b.metrics.take_row_errors();
            for (sum, wing) in errors.iter_mut().zip(e) {
                *sum += wing / workers;
            }
        }
        let st = self.session.status();
        let agg = &st.aggregate;
        let s = self.session.learner().last_stats();
        self.csv.serialize(MetricsRow {
            step: step + 1,
            avg_reward: agg.current_avg_reward.unwrap_or(f64::NAN),
            mean_abs_error_deg_1: errors[0],
            mean_abs_error_deg_2: errors[1],
            mean_abs_error_deg_3: errors[2],
            mean_abs_error_deg_4: errors[3],
            terminations: agg.terminations,
            critic_loss: s.map(|s| s.critic_loss),
            actor_loss: s.map(|s| s.actor_loss),
            alpha: self.session.learner().sac().alpha(),
            updates: st.updates,
            policy_version: st.policy_version,
            skipped_updates: st.skipped_updates,
            supervisor_overrides: self.benches.iter().map(|b| b.worker.overrides()).sum(),
        })?;
        Ok(())
    }

    /// Flushes the files, writes summary.json (with its 4000-step evaluation) and returns it.
    pub fn close(mut self, wall_seconds: f64) -> Result<Summary> {
        self.csv.flush()?;
        self.term_log.flush()?;
        self.store.flush()?;
        for (i, b) in self.benches.iter().enumerate() {
            let v = b.worker.policy_version().unwrap_or(0);
            self.session.report(i as u32, b.report(v));
        }
        let summary = self.session.summary(wall_seconds)?;
        write_json(&self.out.join("summary.json"), &summary)?;
        Ok(summary)
    }
}
