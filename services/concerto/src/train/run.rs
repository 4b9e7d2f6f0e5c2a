//! The embedded training loop and its outputs: DIR/metrics.csv, DIR/policies (sled), DIR/summary.json,
//! DIR/config.json (the resolved configuration) and DIR/terminations.csv (the env step of every 90° event).

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use concerto_composer::ComposerMode;
use concerto_learner::{Learner, Publication};
use concerto_rollout::{TrainController, Worker, evaluate};
use concerto_sac::{ActorKind, Policy};
use concerto_store::PolicyStore;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use super::config::resolve;
use super::metrics::RunMetrics;
use crate::args::ConditionArgs;
use crate::paper;

#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    pub condition: ConditionArgs,
    /// Classical partner of the policy; `none` = pure SAC on every slot (§4.2).
    #[arg(long, default_value = "pid")]
    pub controller: TrainController,
    /// Actor network (default: the preset's).
    #[arg(long)]
    pub actor: Option<ActorKind>,
    /// Hyper-parameter preset: `default` (what works here) or `paper` (§4.1 exactly).
    #[arg(long, default_value = "default")]
    pub preset: String,
    /// Environment steps (0.5 ms each), summed over workers.
    #[arg(long, default_value_t = 450_000)]
    pub steps: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Rollout workers (benches) feeding the one learner.
    #[arg(long, default_value_t = 1)]
    pub workers: u32,
    /// TOML file with [sac], [rollout] and [learner] tables overriding the preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Publish SAC's actor as is: no rule-based policy composer (the §4.4 ablation).
    #[arg(long)]
    pub no_composer: bool,
    /// Rule set of the composer: `faithful` (Algorithm 2 as printed) or `guarded` (plus the
    /// drawdown guard of docs/composer.md). Default: the configuration's (faithful).
    #[arg(long, conflicts_with = "no_composer")]
    pub composer_mode: Option<String>,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

/// DIR/summary.json, exactly the fields the issue names. Avg rewards are the paper's cost.
#[derive(Debug, Serialize)]
struct Summary {
    best_avg_reward: Option<f64>,
    final_avg_reward: Option<f64>,
    eval_avg_reward: Option<f64>,
    steps_to_paper_target: Option<u64>,
    first500_mean_abs_error_deg: Option<f64>,
    last500_mean_abs_error_deg: Option<f64>,
    damage_events: u64,
    terminations: u64,
    env_steps: u64,
    updates: u64,
    wall_seconds: f64,
    updates_per_second: f64,
    seed: u64,
    condition: String,
}

const ROW_EVERY: u64 = 1000;

pub fn run(a: TrainArgs) -> Result<()> {
    let (condition, params, realism) = a.condition.resolve()?;
    let mut cfg = resolve(&a.preset, a.config.as_deref())?;
    cfg.sac.seed = a.seed;
    cfg.rollout.controller = a.controller;
    if let Some(actor) = a.actor {
        cfg.sac.actor = actor;
    }
    if a.no_composer {
        cfg.learner.composer = None;
    }
    if let Some(mode) = &a.composer_mode {
        let c =
            cfg.learner.composer.as_mut().context(
                "--composer-mode needs the composer, which the configuration turned off",
            )?;
        c.mode = match mode.as_str() {
            "faithful" => ComposerMode::Faithful,
            "guarded" => ComposerMode::Guarded,
            other => anyhow::bail!("--composer-mode must be faithful or guarded, got `{other}`"),
        };
    }
    anyhow::ensure!(a.workers >= 1, "--workers must be at least 1");
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    std::fs::write(a.out.join("config.json"), serde_json::to_vec_pretty(&cfg)?)?;

    let device = concerto_sac::cpu_device();
    let mut learner = Learner::new(cfg.learner.clone(), &cfg.sac, cfg.rollout.layout(), &device)?;
    let spec = learner.sac().actor_spec().clone();
    let store_dir = a.out.join("policies");
    if store_dir.exists() {
        std::fs::remove_dir_all(&store_dir)
            .with_context(|| format!("cannot clear {}", store_dir.display()))?;
    }
    let store = PolicyStore::open(&store_dir)?;
    store.set_info("actor_spec", &spec)?;
    store.set_info("run_config", &cfg)?;
    let mut workers = (0..a.workers)
        .map(|id| Worker::new(id, &cfg.rollout, &condition, &params, &realism, a.seed))
        .collect::<Result<Vec<_>, _>>()?;

    let publish = |p: &Publication, workers: &mut [Worker]| -> Result<()> {
        store.put(p.lineage.version, &p.lineage, &p.weights)?;
        for w in workers.iter_mut() {
            w.set_policy(Policy::from_weights(&spec, &p.weights)?, p.lineage.version);
        }
        Ok(())
    };
    if let Some(p) = learner.maybe_publish()? {
        publish(&p, &mut workers)?;
    }

    let mut csv = std::io::BufWriter::new(std::fs::File::create(a.out.join("metrics.csv"))?);
    writeln!(
        csv,
        "step,avg_reward,mean_abs_error_deg_1,mean_abs_error_deg_2,mean_abs_error_deg_3,mean_abs_error_deg_4,terminations,critic_loss,actor_loss,alpha,updates,policy_version,skipped_updates,supervisor_overrides"
    )?;
    let mut m = RunMetrics::new(paper::pid_rl_value(condition.name));
    let bar = ProgressBar::new(a.steps);
    bar.set_style(ProgressStyle::with_template(
        "{bar:30} {pos}/{len} env steps  {msg}",
    )?);
    let start = Instant::now();
    let span = tracing::info_span!("train", condition = %condition.name, seed = a.seed, workers = a.workers);
    let _enter = span.enter();
    let mut buf = Vec::new();
    let mut term_log =
        std::io::BufWriter::new(std::fs::File::create(a.out.join("terminations.csv"))?);
    writeln!(term_log, "env_step,worker")?;
    for step in 0..a.steps {
        let w = &mut workers[(step % u64::from(a.workers)) as usize];
        let report = w.step(&mut buf)?;
        m.record(report.cost, &report.errors, report.terminated);
        if report.terminated {
            writeln!(term_log, "{},{}", step + 1, w.id())?;
        }
        if !buf.is_empty() {
            learner.ingest(&buf)?;
            buf.clear();
            learner.train()?;
            if let Some(p) = learner.maybe_publish()? {
                publish(&p, &mut workers)?;
            }
        }
        if (step + 1) % ROW_EVERY == 0 {
            let e = m.take_row_errors();
            let s = learner.last_stats();
            let f = |v: Option<f32>| v.map_or(String::new(), |x| x.to_string());
            writeln!(
                csv,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                step + 1,
                m.avg().unwrap_or(f64::NAN),
                e[0],
                e[1],
                e[2],
                e[3],
                m.terminations,
                f(s.map(|s| s.critic_loss)),
                f(s.map(|s| s.actor_loss)),
                learner.sac().alpha(),
                learner.sac().num_updates(),
                learner.version(),
                learner.sac().num_skipped(),
                workers.iter().map(Worker::overrides).sum::<u64>()
            )?;
            if (step + 1) % (10 * ROW_EVERY) == 0 || step + 1 == a.steps {
                let secs = start.elapsed().as_secs_f64();
                bar.set_position(step + 1);
                bar.set_message(format!(
                    "{:.0} steps/s  {:.0} upd/s  avg {:.4}  best {:.4}  term {}{}",
                    (step + 1) as f64 / secs,
                    learner.sac().num_updates() as f64 / secs,
                    m.avg().unwrap_or(f64::NAN),
                    m.best_avg.unwrap_or(f64::NAN),
                    m.terminations,
                    match learner.sac().num_skipped() {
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

    let final_policy = Policy::from_weights(&spec, &learner.sac().actor_weights())?;
    let eval = evaluate(
        &final_policy,
        &cfg.rollout,
        &condition,
        &params,
        &realism,
        4000,
    )?;
    let updates = learner.sac().num_updates();
    let summary = Summary {
        best_avg_reward: m.best_avg,
        final_avg_reward: m.avg(),
        eval_avg_reward: eval.avg_reward,
        steps_to_paper_target: m.steps_to_target,
        first500_mean_abs_error_deg: m.first500(),
        last500_mean_abs_error_deg: m.last500(),
        damage_events: m.damage_events,
        terminations: m.terminations,
        env_steps: m.env_steps,
        updates,
        wall_seconds: wall,
        updates_per_second: updates as f64 / wall,
        seed: a.seed,
        condition: condition.name.to_string(),
    };
    std::fs::write(
        a.out.join("summary.json"),
        serde_json::to_vec_pretty(&summary)?,
    )?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(())
}
