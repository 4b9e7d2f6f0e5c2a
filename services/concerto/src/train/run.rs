//! The embedded training loop: benches and the experiment's [`Session`] in one process, in a
//! fixed order, so that one seed gives one run, bit for bit. Outputs: DIR/metrics.csv,
//! DIR/policies (sled), DIR/summary.json, DIR/config.json (the resolved configuration),
//! DIR/experiment.json (the run spec), DIR/terminations.csv (the env step of every 90° event) and,
//! with `--realism`, DIR/benches.json (the bench each worker drew).

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use concerto_experiment::{BatchIn, Effects, Limits, Session, WorkerReport, paper};
use concerto_learner::{FlatBatch, Publication};
use concerto_policy::RunMetrics;
use concerto_rollout::Worker;
use concerto_sac::Policy;
use concerto_store::PolicyStore;
use indicatif::{ProgressBar, ProgressStyle};

use crate::args::SpecArgs;

#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    pub spec: SpecArgs,
    /// Environment steps (0.5 ms each), summed over workers.
    #[arg(long, default_value_t = 450_000)]
    pub steps: u64,
    /// Rollout workers (benches) feeding the one learner.
    #[arg(long, default_value_t = 1)]
    pub workers: u32,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Print summary.json on stdout instead of one sentence.
    #[arg(long)]
    pub json: bool,
}

const ROW_EVERY: u64 = 1000;

/// The embedded side of a step: the policy store, and the new version for every bench.
struct TrainEffects<'a> {
    store: &'a PolicyStore,
    published: Vec<Publication>,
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

pub fn run(a: TrainArgs) -> Result<()> {
    anyhow::ensure!(a.workers >= 1, "--workers must be at least 1");
    let run = a.spec.resolve(&Limits::default())?;
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    std::fs::write(
        a.out.join("config.json"),
        serde_json::to_vec_pretty(&run.config)?,
    )?;
    std::fs::write(
        a.out.join("experiment.json"),
        serde_json::to_vec_pretty(&run.spec)?,
    )?;
    let store_dir = a.out.join("policies");
    if store_dir.exists() {
        std::fs::remove_dir_all(&store_dir)
            .with_context(|| format!("cannot clear {}", store_dir.display()))?;
    }
    let store = PolicyStore::open(&store_dir)?;
    let device = concerto_sac::cpu_device();
    let mut session = Session::new(run.clone(), &device)?;
    let spec = session.learner().sac().actor_spec().clone();
    store.set_info("actor_spec", &spec)?;
    store.set_info("run_config", &run.config)?;
    store.set_info("run_spec", &run.spec)?;
    let target = paper::pid_rl_value(run.condition.name);
    if run.benches.is_some() {
        // Which bench each worker flies (its draw of the --realism distribution).
        let drawn: Vec<_> = (0..a.workers)
            .map(|id| serde_json::json!({ "worker": id, "realism": run.bench_for(u64::from(id)) }))
            .collect();
        std::fs::write(
            a.out.join("benches.json"),
            serde_json::to_vec_pretty(&drawn)?,
        )?;
    }
    let mut benches = (0..a.workers)
        .map(|id| {
            let c = &run.config;
            // Each bench is its own draw when the spec has a distribution (`--realism`).
            Worker::new(
                id,
                &c.rollout,
                &run.condition,
                &run.params,
                &run.bench_for(u64::from(id)),
                c.sac.seed,
            )
            .map(|worker| Bench {
                worker,
                metrics: RunMetrics::new(target),
                sequence: 0,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut fx = TrainEffects {
        store: &store,
        published: Vec::new(),
    };
    let hand_out = |fx: &mut TrainEffects, benches: &mut [Bench]| -> Result<()> {
        for p in fx.published.drain(..) {
            for b in benches.iter_mut() {
                b.worker
                    .set_policy(Policy::from_weights(&spec, &p.weights)?, p.lineage.version);
            }
        }
        Ok(())
    };
    session.publish_pending(0, &mut fx)?;
    hand_out(&mut fx, &mut benches)?;

    let mut csv = std::io::BufWriter::new(std::fs::File::create(a.out.join("metrics.csv"))?);
    writeln!(
        csv,
        "step,avg_reward,mean_abs_error_deg_1,mean_abs_error_deg_2,mean_abs_error_deg_3,mean_abs_error_deg_4,terminations,critic_loss,actor_loss,alpha,updates,policy_version,skipped_updates,supervisor_overrides"
    )?;
    let bar = ProgressBar::new(a.steps);
    bar.set_style(ProgressStyle::with_template(
        "{bar:30} {pos}/{len} env steps  {msg}",
    )?);
    let start = Instant::now();
    let span = tracing::info_span!("train", condition = %run.condition.name, seed = run.spec.seed, workers = a.workers);
    let _enter = span.enter();
    let mut buf = Vec::new();
    let mut term_log =
        std::io::BufWriter::new(std::fs::File::create(a.out.join("terminations.csv"))?);
    writeln!(term_log, "env_step,worker")?;
    let workers = u64::from(a.workers);
    for step in 0..a.steps {
        let id = (step % workers) as u32;
        let b = &mut benches[id as usize];
        let report = b.worker.step(&mut buf)?;
        b.metrics
            .record(report.cost, &report.errors, report.terminated);
        if report.terminated {
            writeln!(term_log, "{},{}", step + 1, id)?;
        }
        // Every transition is its own batch: the learner trains after each, as Algorithm 1 does.
        for t in buf.drain(..) {
            b.sequence += 1;
            let wr = b.report(t.policy_version);
            let batch = BatchIn {
                worker: id,
                sequence: b.sequence,
                policy_version: t.policy_version,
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
            session.step(&batch, &mut fx)?;
        }
        hand_out(&mut fx, &mut benches)?;
        if (step + 1) % ROW_EVERY == 0 {
            let mut errors = [0.0; 4];
            for (i, b) in benches.iter_mut().enumerate() {
                let v = b.worker.policy_version().unwrap_or(0);
                session.report(i as u32, b.report(v));
                let e = b.metrics.take_row_errors();
                for (sum, wing) in errors.iter_mut().zip(e) {
                    *sum += wing / f64::from(a.workers);
                }
            }
            let st = session.status();
            let agg = &st.aggregate;
            let s = session.learner().last_stats();
            let f = |v: Option<f32>| v.map_or(String::new(), |x| x.to_string());
            writeln!(
                csv,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                step + 1,
                agg.current_avg_reward.unwrap_or(f64::NAN),
                errors[0],
                errors[1],
                errors[2],
                errors[3],
                agg.terminations,
                f(s.map(|s| s.critic_loss)),
                f(s.map(|s| s.actor_loss)),
                session.learner().sac().alpha(),
                st.updates,
                st.policy_version,
                st.skipped_updates,
                benches.iter().map(|b| b.worker.overrides()).sum::<u64>()
            )?;
            if (step + 1) % (10 * ROW_EVERY) == 0 || step + 1 == a.steps {
                let secs = start.elapsed().as_secs_f64();
                bar.set_position(step + 1);
                bar.set_message(format!(
                    "{:.0} steps/s  {:.0} upd/s  avg {:.4}  best {:.4}  term {}{}",
                    (step + 1) as f64 / secs,
                    st.updates as f64 / secs,
                    agg.current_avg_reward.unwrap_or(f64::NAN),
                    agg.best_avg_reward.unwrap_or(f64::NAN),
                    agg.terminations,
                    match st.skipped_updates {
                        0 => String::new(),
                        n => format!("  skipped {n}"),
                    }
                ));
            }
        }
    }
    csv.flush()?;
    term_log.flush()?;
    bar.finish();
    let wall = start.elapsed().as_secs_f64();
    store.flush()?;
    for (i, b) in benches.iter().enumerate() {
        let v = b.worker.policy_version().unwrap_or(0);
        session.report(i as u32, b.report(v));
    }
    let summary = session.summary(wall)?;
    std::fs::write(
        a.out.join("summary.json"),
        serde_json::to_vec_pretty(&summary)?,
    )?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        let pid = run.pid_1000hz_cost();
        println!(
            "{} Run directory: {}",
            summary.sentence(pid),
            a.out.display()
        );
    }
    Ok(())
}
