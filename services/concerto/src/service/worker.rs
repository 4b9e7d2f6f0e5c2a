//! `concerto worker --learner URL --experiment ID`: a simulated bench feeding a remote learner.
//!
//! The bench loop (`Worker::step`) runs on its own std thread and never waits on the network inside a
//! slot: new policies are swapped in between slots (an atomic version check, then a mutex take), and
//! finished batches go to the async side through a bounded channel. The async side keeps every batch
//! until the learner acknowledges it (bounded: when `--buffer-batches` are unacknowledged the bench
//! thread waits between slots — backpressure — instead of dropping), reconnects with jittered
//! exponential backoff, and resends what is unacknowledged; the learner's (worker id, sequence) ledger
//! makes a resend count once.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use concerto_client::{
    PolicySlot, UploadConfig, UploadStatus, Uploader, WorkerIdentity, watch_policies,
};
use concerto_experiment::{Aggregate, RunConfig, Summary, WorkerReport, paper};
use concerto_policy::{Batch, Batcher, RunMetrics};
use concerto_rollout::{Worker, evaluate};
use serde::Serialize;
use tokio::sync::mpsc;

use crate::args::ConnectArgs;

#[derive(Args, Debug)]
pub struct WorkerArgs {
    #[command(flatten)]
    pub connect: ConnectArgs,
    /// Experiment id (from `concerto experiment create`).
    #[arg(long, required_unless_present = "farm", conflicts_with = "farm")]
    pub experiment: Option<String>,
    /// Fly the experiment the learner's farm needs most (`AssignWorker`), move on to the next when
    /// it finishes, exit 0 when the farm has finished.
    #[arg(long)]
    pub farm: bool,
    /// A fixed worker id, for a bench that wants a number. Without it the worker registers by
    /// name and the learner gives the name an id (kept: a restart resumes its sequence).
    #[arg(long, conflicts_with = "worker_name")]
    pub worker_id: Option<u32>,
    /// The name to register [default: this host's name, so every compose or swarm replica differs].
    #[arg(long)]
    pub worker_name: Option<String>,
    /// Check that the experiment trains on this condition. The bench is built from the
    /// experiment's own spec (condition, custom fields, plant), which the learner sends.
    #[arg(long)]
    pub condition: Option<concerto_plant::NamedCondition>,
    /// A TOML file with a `[plant]` table and an optional `[realism]` table to fly instead of the
    /// experiment's plant: a bench that differs from the learner's spec on purpose.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Env steps (0.5 ms each) to run, then flush, write the summary and exit; 0 = run until SIGTERM.
    #[arg(long, default_value_t = 0)]
    pub steps: u64,
    /// Transitions per batch.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Unacknowledged batches kept for resending; beyond it the bench waits (between slots).
    #[arg(long, default_value_t = 1024)]
    pub buffer_batches: usize,
    /// Write a JSON status (acknowledged counts, versions, reconnects) here after every acknowledgement.
    #[arg(long)]
    pub status_file: Option<PathBuf>,
    /// Write summary.json (same keys as `concerto train`) here at the end of a bounded run.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Unacknowledged batches in flight while connected: paces the bench to the learner (the
    /// update-to-data ratio), like the embedded run.
    #[arg(long, default_value_t = 4)]
    pub max_in_flight: usize,
    /// Seconds between polls of the latest policy version (acks also announce new versions).
    #[arg(long, default_value_t = 0.25)]
    pub poll_secs: f64,
}

/// Connect-and-register attempts before giving up on an unreachable learner (about 5 minutes).
const REGISTER_ATTEMPTS: u32 = 62;

/// What the bench thread reports at the end.
struct BenchEnd {
    metrics: RunMetrics,
}

#[derive(Debug, Default, Clone, Serialize)]
struct WorkerStatusFile {
    worker_id: u32,
    /// The name registered (absent for a fixed worker id).
    #[serde(skip_serializing_if = "Option::is_none")]
    worker_name: Option<String>,
    experiment: String,
    #[serde(flatten)]
    upload: UploadStatus,
    finished: bool,
}

fn write_status(path: &Option<PathBuf>, s: &WorkerStatusFile) {
    let Some(p) = path else { return };
    let tmp = p.with_extension("tmp");
    if let Ok(b) = serde_json::to_vec_pretty(s)
        && std::fs::write(&tmp, b).is_ok()
    {
        let _ = std::fs::rename(&tmp, p);
    }
}

/// The bench thread: steps the worker, swaps policies between slots, hands batches on.
#[allow(clippy::too_many_arguments)]
fn bench_thread(
    mut w: Worker,
    steps: u64,
    batch: usize,
    slot: Arc<PolicySlot>,
    tx: mpsc::Sender<Batch>,
    stop: Arc<AtomicBool>,
    target: Option<f64>,
    env_steps: Arc<AtomicU64>,
) -> Result<BenchEnd> {
    let mut m = RunMetrics::new(target);
    let mut batcher = Batcher::new(batch)?;
    let mut buf = Vec::new();
    let mut have = 0u64;
    let mut step = 0u64;
    while (steps == 0 || step < steps) && !stop.load(Ordering::Relaxed) {
        // Between slots: swap in a newer policy if one arrived.
        if let Some((p, v)) = slot.take_newer(have) {
            w.set_policy(p, v);
            have = v;
        }
        let report = w.step(&mut buf)?;
        m.record(report.cost, &report.errors, report.terminated);
        step += 1;
        for t in buf.drain(..) {
            if let Some(b) = batcher.push(t, &m)
                && tx.blocking_send(b).is_err()
            {
                return Ok(BenchEnd { metrics: m });
            }
        }
        if step.is_multiple_of(1024) {
            env_steps.store(step, Ordering::Relaxed);
        }
    }
    env_steps.store(step, Ordering::Relaxed);
    if let Some(b) = batcher.flush(&m) {
        let _ = tx.blocking_send(b);
    }
    Ok(BenchEnd { metrics: m })
}

pub fn run(a: WorkerArgs) -> Result<()> {
    anyhow::ensure!(a.batch >= 1, "--batch must be at least 1");
    anyhow::ensure!(a.buffer_batches >= 1, "--buffer-batches must be at least 1");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    rt.block_on(run_async(a))
}

/// Who this worker registers as: `--worker-id`, else `--worker-name`, else the host name.
fn identity(a: &WorkerArgs) -> Result<WorkerIdentity> {
    if let Some(id) = a.worker_id {
        return Ok(WorkerIdentity::Id(id));
    }
    if let Some(n) = &a.worker_name {
        return Ok(WorkerIdentity::Name(n.clone()));
    }
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .unwrap_or_default();
    anyhow::ensure!(
        !host.is_empty(),
        "this host has no name to register with: pass --worker-name or --worker-id"
    );
    Ok(WorkerIdentity::Name(host))
}

/// How long a farm worker waits before asking again when no experiment is running.
const FARM_POLL: Duration = Duration::from_secs(2);

async fn run_async(a: WorkerArgs) -> Result<()> {
    let connector = a.connect.connector()?;
    let who = identity(&a)?;
    let term = Arc::new(AtomicBool::new(false));
    {
        let term = term.clone();
        tokio::spawn(async move {
            super::server::terminated().await;
            term.store(true, Ordering::Relaxed);
        });
    }
    if !a.farm {
        let id = a.experiment.clone().unwrap_or_default();
        return run_experiment(&a, &connector, &who, &id, &term).await;
    }
    let mut attempt = 0;
    while !term.load(Ordering::Relaxed) {
        let assigned = match connector.connect().await {
            Ok(c) => c.assign().await,
            Err(e) => Err(e),
        };
        match assigned {
            Ok((Some(id), _)) => {
                attempt = 0;
                tracing::info!(experiment = %id, "farm: assigned");
                run_experiment(&a, &connector, &who, &id, &term).await?;
            }
            Ok((None, true)) => {
                println!("the farm has finished: every experiment reached its max_env_steps");
                return Ok(());
            }
            Ok((None, false)) => tokio::time::sleep(FARM_POLL).await,
            Err(e) if e.is_permanent() || attempt + 1 >= REGISTER_ATTEMPTS => {
                return Err(e).with_context(|| format!("learner {}", a.connect.learner));
            }
            Err(e) => {
                tracing::info!("farm: {e}; retrying");
                tokio::time::sleep(concerto_client::backoff(attempt)).await;
                attempt += 1;
            }
        }
    }
    Ok(())
}

/// Fly experiment `experiment` until its end (`max_env_steps`), `--steps`, or SIGTERM (`term`).
async fn run_experiment(
    a: &WorkerArgs,
    connector: &concerto_client::Connector,
    who: &WorkerIdentity,
    experiment: &str,
    term: &Arc<AtomicBool>,
) -> Result<()> {
    let start = Instant::now();
    // Connect and register (with backoff: the learner may be starting or restoring).
    let (client, reg) = connector
        .register_with_retry(experiment, who, REGISTER_ATTEMPTS)
        .await
        .with_context(|| format!("learner {}, {who}", a.connect.learner))?;
    tracing::info!(%who, worker_id = reg.worker_id, last_sequence = reg.last_sequence, "registered");
    if reg.finished {
        println!(
            "experiment `{experiment}` is finished (it reached its max_env_steps); nothing to do"
        );
        return Ok(());
    }
    // The bench is the experiment's own: its spec, resolved here as the learner resolved it.
    let mut run_spec = super::spec_proto::from_proto(
        reg.spec
            .as_ref()
            .context("the learner sent no experiment spec (is it older than this worker?)")?,
    )
    .map_err(|e| anyhow::anyhow!("the learner's experiment spec: {e}"))?;
    if let Some(p) = &a.params {
        run_spec.plant_toml =
            std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    }
    let run = run_spec
        .resolve(&concerto_experiment::Limits {
            max_replay_bytes: u64::MAX, // the learner's replay, not ours
            ..Default::default()
        })
        .map_err(|e| match &a.params {
            Some(p) if e.field.starts_with("plant_toml") => {
                anyhow::anyhow!("{}: {e}", p.display())
            }
            _ => anyhow::anyhow!("the learner's experiment spec: {e}"),
        })?;
    // The worker's own draw when the experiment has a bench distribution (keyed by the durable
    // worker id, so a restarted worker flies the same bench).
    let plan = run.bench_plan(u64::from(reg.worker_id));
    if run.benches.is_some() {
        tracing::info!(worker = reg.worker_id, bench = ?plan.first(), "flying this worker's draw of the experiment's bench distribution");
    }
    let (condition, params) = (run.condition, run.params);
    if let Some(c) = a.condition
        && c != run.spec.condition
    {
        bail!(
            "--condition {c}, but experiment `{experiment}` trains on `{}`",
            run.spec.condition
        );
    }
    let cfg: RunConfig = serde_json::from_str(&reg.run_config_json)
        .context("learner sent an unreadable run configuration")?;
    let spec = reg.actor_spec.clone();
    let worker = Worker::new(
        reg.worker_id,
        &cfg.rollout,
        &condition,
        &params,
        &plan,
        cfg.sac.seed,
    )?;
    if worker_obs_dim(&cfg) != reg.obs_dim {
        bail!(
            "observation size {} differs from the learner's {}",
            worker_obs_dim(&cfg),
            reg.obs_dim
        );
    }

    let slot = Arc::new(PolicySlot::default());
    // The bench starts with a policy, as in the embedded run (without one no transition is made).
    let t0 = Instant::now();
    loop {
        match client.fetch_policy(experiment, 0, &spec).await {
            Ok((v, p)) => {
                slot.put(p, v);
                break;
            }
            Err(e) if e.is_permanent() || t0.elapsed() > Duration::from_secs(60) => {
                bail!("no policy from the learner: {e}")
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
    let stop = Arc::new(AtomicBool::new(false));
    let wake = Arc::new(tokio::sync::Notify::new());
    let poller = tokio::spawn(watch_policies(
        client.clone(),
        experiment.to_string(),
        spec.clone(),
        slot.clone(),
        wake.clone(),
        Duration::from_secs_f64(a.poll_secs.max(0.01)),
        stop.clone(),
    ));
    let (btx, mut brx) = mpsc::channel::<Batch>(4);
    let env_steps = Arc::new(AtomicU64::new(0));
    let bench = {
        let (slot, stop, env_steps) = (slot.clone(), stop.clone(), env_steps.clone());
        let (steps, batch) = (a.steps, a.batch);
        let target = paper::pid_rl_value(condition.name);
        std::thread::Builder::new()
            .name("bench".into())
            .spawn(move || bench_thread(worker, steps, batch, slot, btx, stop, target, env_steps))?
    };

    let mut st = WorkerStatusFile {
        worker_id: reg.worker_id,
        worker_name: match &who {
            WorkerIdentity::Name(n) => Some(n.clone()),
            WorkerIdentity::Id(_) => None,
        },
        experiment: experiment.to_string(),
        ..Default::default()
    };
    let mut up = Uploader::new(
        connector.clone(),
        client,
        &reg,
        experiment.to_string(),
        who.clone(),
        UploadConfig {
            buffer_batches: a.buffer_batches,
            max_in_flight: a.max_in_flight,
            ..UploadConfig::default()
        },
    );
    // SIGTERM stops the bench first, so that the flush sees its last batch.
    let on_term = {
        let (stop, term) = (stop.clone(), term.clone());
        async move {
            while !term.load(Ordering::Relaxed) {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            stop.store(true, Ordering::Relaxed);
        }
    };
    let uploaded = up
        .run(&mut brx, on_term, |s, latest| {
            st.upload = s.clone();
            if latest > slot.latest() {
                wake.notify_one();
            }
            write_status(&a.status_file, &st);
        })
        .await;
    if up.status().experiment_finished {
        tracing::info!("the experiment reached its max_env_steps; stopping the bench");
    }
    stop.store(true, Ordering::Relaxed);
    drop(brx);
    let end = bench
        .join()
        .map_err(|_| anyhow::anyhow!("bench thread panicked"))??;
    poller.abort();
    uploaded.context("upload")?;
    st.upload = up.status().clone();
    st.upload.env_steps = end.metrics.env_steps;
    st.finished = true;
    write_status(&a.status_file, &st);
    println!("{}", serde_json::to_string(&st)?);
    if let Some(out) = &a.out {
        // A farm worker flies several experiments: one directory each.
        let out = if a.farm {
            out.join(experiment)
        } else {
            out.clone()
        };
        std::fs::create_dir_all(&out)?;
        let client = up.client();
        let updates = client
            .experiment(experiment)
            .await
            .map_or(0, |s| s.learner_step);
        let eval = match client.fetch_policy(experiment, 0, &spec).await {
            Ok((_, p)) => {
                evaluate(&p, &cfg.rollout, &condition, &params, plan.first(), 4000)?.avg_reward
            }
            Err(_) => None,
        };
        let wall = start.elapsed().as_secs_f64();
        let m = &end.metrics;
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
            wall,
            cfg.sac.seed,
            condition.name.as_str(),
        );
        std::fs::write(out.join("summary.json"), serde_json::to_vec_pretty(&s)?)?;
    }
    Ok(())
}

fn worker_obs_dim(cfg: &RunConfig) -> usize {
    cfg.rollout.layout().obs_dim()
}
