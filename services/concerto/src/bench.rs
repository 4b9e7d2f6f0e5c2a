//! `concerto bench ...`: throughput figures (recorded in docs/performance.md with their commands).

use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use concerto_plant::{NamedCondition, Plant, PlantParams, TandemWingPlant};

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Plant steps per second on one thread (4 wings, RK4, 2 substeps per 0.5 ms step).
    Plant(PlantBench),
    /// SAC updates per second at batch 128 with the default actor and critics, and actor inference
    /// latency at batch 1.
    Sac(SacBench),
    /// Transitions per second the gRPC learner accepts from 4 local workers (replay inserts, no updates).
    Ingest(crate::ingest_bench::IngestBench),
}

#[derive(Args, Debug)]
pub struct SacBench {
    /// Seconds to time updates for.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Hyper-parameter preset whose networks are timed.
    #[arg(long, default_value = "default")]
    pub preset: String,
    /// Actor network to time instead of the preset's (`concerto` or `mlp`).
    #[arg(long)]
    pub actor: Option<concerto_sac::ActorKind>,
    /// A run config (TOML with `[sac]`, `[rollout]`, `[learner]` tables, as `train --config`)
    /// over the preset, e.g. deploy/realism/history8-utd3-wide.toml: its networks, batch and
    /// observation layout are the ones timed.
    #[arg(long)]
    pub config: Option<std::path::PathBuf>,
    /// Cores one update runs on (`[learner] threads`): from 2 on, its critic and actor halves at once.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub threads: u32,
    /// Experiments of this shape updated together as one group (a leading experiment axis).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=1024))]
    pub experiments: u32,
    /// Instead: one experiment on 1 and on `--threads` threads, and `--threads` one-thread
    /// experiments at once on their own threads (work that shares nothing: what the cores give
    /// any work, the reference for a split of one update), taking turns in short blocks for
    /// `--seconds` in all, so that a noisy machine's slow spells fall on all three alike.
    #[arg(long, conflicts_with = "experiments")]
    pub scaling: bool,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct PlantBench {
    /// Seconds to measure for.
    #[arg(long, default_value_t = 2.0)]
    pub seconds: f64,
    #[arg(long)]
    pub json: bool,
}

pub fn run(b: BenchCommand) -> Result<()> {
    match b {
        BenchCommand::Plant(a) => plant(a),
        BenchCommand::Sac(a) => sac(a),
        BenchCommand::Ingest(a) => crate::ingest_bench::run(a),
    }
}

fn scaling(
    a: &SacBench,
    cfg: &concerto_sac::SacConfig,
    layout: concerto_sac::ObsLayout,
) -> Result<()> {
    anyhow::ensure!(
        a.threads >= 2,
        "--scaling compares one thread with --threads N >= 2"
    );
    let r = concerto_sac::bench_scaling(cfg, layout, a.seconds, a.threads as usize)?;
    let (many, apart) = (r.many / r.one, r.apart / r.one);
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "threads": r.threads,
                "batch_size": cfg.batch_size,
                "critic_hidden": cfg.critic_hidden,
                "obs_dim": layout.obs_dim(),
                "one_thread_updates_per_second": r.one,
                "threads_updates_per_second": r.many,
                "apart_updates_per_second": r.apart,
                "threads_over_one": many,
                "apart_over_one": apart,
                "blocks": r.blocks,
            })
        );
    } else {
        println!(
            "sac scaling ({:?} actor, critics {:?}, obs {}, batch {}; {} blocks of each): one thread {:.0} updates/s; {} threads {:.0} ({many:.2}× one); {} one-thread experiments at once {:.0} in all ({apart:.2}× one: what the cores give work that shares nothing), so {} threads reach {:.0} % of that",
            cfg.actor,
            cfg.critic_hidden,
            layout.obs_dim(),
            cfg.batch_size,
            r.blocks,
            r.one,
            r.threads,
            r.many,
            r.threads,
            r.apart,
            r.threads,
            100.0 * many / apart,
        );
    }
    Ok(())
}

fn sac(a: SacBench) -> Result<()> {
    let (mut cfg, layout) = match &a.config {
        None => (
            concerto_sac::preset(&a.preset)?,
            concerto_rollout::RolloutConfig::default().layout(),
        ),
        Some(path) => {
            // Resolved as a run's spec is, so the timed shape is the one `train --config` trains.
            let mut spec = concerto_experiment::RunSpec::new(NamedCondition::Hz40Standard);
            spec.preset = a.preset.clone();
            spec.config_toml = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            let run = spec
                .resolve(&concerto_experiment::Limits::default())
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            (run.config.sac, run.config.rollout.layout())
        }
    };
    if let Some(actor) = a.actor {
        cfg.actor = actor;
    }
    if a.scaling {
        return scaling(&a, &cfg, layout);
    }
    let r = concerto_sac::bench_updates(
        &cfg,
        layout,
        a.seconds,
        a.experiments as usize,
        a.threads as usize,
    )?;
    if a.json {
        println!(
            "{}",
            serde_json::json!({
                "experiments": r.experiments,
                "threads": a.threads,
                "batch_size": cfg.batch_size,
                "critic_hidden": cfg.critic_hidden,
                "obs_dim": layout.obs_dim(),
                "updates_per_second": r.updates_per_second,
                "total_updates_per_second": r.total_updates_per_second,
                "inference_us": r.inference_us,
            })
        );
    } else {
        println!(
            "sac ({} preset{}, {:?} actor, critics {:?}, obs {}, batch {}, {} thread(s), {} experiment(s) per group): {:.0} updates/s per experiment, {:.0} in total; inference {:.2} µs deterministic, {:.2} µs stochastic (batch 1)",
            a.preset,
            a.config
                .as_ref()
                .map_or(String::new(), |p| format!(" + {}", p.display())),
            cfg.actor,
            cfg.critic_hidden,
            layout.obs_dim(),
            cfg.batch_size,
            a.threads,
            r.experiments,
            r.updates_per_second,
            r.total_updates_per_second,
            r.inference_us,
            r.inference_stochastic_us
        );
    }
    Ok(())
}

/// CPU time consumed by the calling thread, s. Wall time on a shared 2-core machine counts the time
/// other processes held the core; the thread's CPU time does not.
pub fn thread_cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the pointer it is given.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn plant(a: PlantBench) -> Result<()> {
    let cond = NamedCondition::Hz40Standard.condition().expect("Table 1");
    let mut plant = TandemWingPlant::new(&PlantParams::default(), &cond)?;
    let bias = plant.dynamics().preload_torque();
    plant.apply_torque(bias);
    let start = Instant::now();
    let cpu0 = thread_cpu_seconds();
    let mut steps = 0u64;
    while start.elapsed().as_secs_f64() < a.seconds {
        for _ in 0..10_000 {
            plant.advance()?;
        }
        steps += 10_000;
        plant.reset();
        plant.apply_torque(bias);
    }
    let wall = start.elapsed().as_secs_f64();
    let cpu = thread_cpu_seconds() - cpu0;
    // Steps per second of the thread's own CPU time: what one dedicated core does.
    let sps = steps as f64 / cpu;
    let wall_sps = steps as f64 / wall;
    if a.json {
        println!(
            "{}",
            serde_json::json!({ "steps_per_second": sps, "wall_steps_per_second": wall_sps })
        );
    } else {
        println!(
            "plant: {sps:.0} steps/s of thread CPU time ({:.2} µs per 0.5 ms step); {wall_sps:.0} steps/s of wall time",
            1e6 / sps
        );
    }
    Ok(())
}
