//! `concerto worker --learner URL --experiment ID`: a simulated bench feeding a remote learner.
//!
//! The bench loop (`Worker::step`) runs on its own std thread and never waits on the network inside a
//! slot: new policies are swapped in between slots (an atomic version check, then a mutex take), and
//! finished batches go to the async side through a bounded channel. The async side keeps every batch
//! until the learner acknowledges it, reconnects with jittered exponential backoff, and resends what
//! is unacknowledged; the learner's (worker id, sequence) ledger makes a resend count once.
//!
//! Who sets the pace (`--pace`): `learner` (the default, for a simulated bench whose time can
//! wait) runs the slots as fast as the learner takes their transitions — when `--buffer-batches`
//! are unacknowledged the bench waits between slots; `realtime` (`--realtime`) runs one 0.5 ms slot
//! per 0.5 ms of wall clock, as a physical bench would, counts every missed slot deadline, and
//! never waits for the learner: a surplus batch is dropped, oldest unsent first, and counted
//! (docs/realtime.md).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use concerto_client::{
    HandOver, PolicySlot, SlotClock, Surplus, UploadConfig, Uploader, WorkerIdentity,
    watch_policies,
};
use concerto_experiment::{Aggregate, RunConfig, Summary, WorkerReport, paper};
use concerto_policy::{Batch, Batcher, RunMetrics};
use concerto_rollout::{Worker, evaluate};
use tokio::sync::mpsc;

use super::worker_status::{BenchCounters, SharedStatus, WorkerStatusFile};
use crate::args::ConnectArgs;

/// Who sets the bench's pace.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchPace {
    /// As fast as the learner takes the transitions: the bench waits when the upload buffer is
    /// full (a simulated bench; `concerto train` and the farms).
    Learner,
    /// One 0.5 ms slot per 0.5 ms of wall clock, as a physical bench; the hand-over never waits
    /// (surplus dropped, oldest unsent first, counted); missed slot deadlines counted.
    Realtime,
}

impl BenchPace {
    fn name(self) -> &'static str {
        match self {
            BenchPace::Learner => "learner",
            BenchPace::Realtime => "realtime",
        }
    }
}

/// The bench's control period: one slot (docs/plant.md).
const SLOT: Duration = Duration::from_micros(500);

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
    /// Unacknowledged batches kept for resending; beyond it the bench waits (`--pace learner`)
    /// or the oldest batch never sent is dropped (`--pace realtime`).
    #[arg(long, default_value_t = 1024)]
    pub buffer_batches: usize,
    /// Who sets the pace: the learner (the bench waits for it) or the wall clock (0.5 ms per
    /// slot; the bench never waits, surplus batches are dropped and counted).
    #[arg(long, value_enum, default_value_t = BenchPace::Learner)]
    pub pace: BenchPace,
    /// Shorthand for `--pace realtime`.
    #[arg(long, conflicts_with = "pace")]
    pub realtime: bool,
    /// Write a JSON status (acknowledged, pending and dropped counts, missed deadlines, buffer
    /// fill, versions, reconnects) here, refreshed after every acknowledgement and every 250 ms.
    #[arg(long)]
    pub status_file: Option<PathBuf>,
    /// Serve the same status as Prometheus metrics on this address (e.g. 127.0.0.1:9101).
    #[arg(long)]
    pub metrics: Option<std::net::SocketAddr>,
    /// Write summary.json (same keys as `concerto train`) here at the end of a bounded run.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Unacknowledged batches in flight while connected. With `--pace learner` this paces the
    /// bench to the learner (the update-to-data ratio), like the embedded run; with `realtime`
    /// the rest waits in the buffer.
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

/// What the bench thread is given besides its worker.
struct BenchPlan {
    steps: u64,
    batch: usize,
    /// `Some` = `--pace realtime`: one slot per period of wall clock.
    realtime: Option<Duration>,
    target: Option<f64>,
}

/// Ask the kernel to run this thread before ordinary ones (SCHED_FIFO, priority 10), as a bench
/// controller's loop would run: on a machine whose cores the learner keeps busy, an ordinary
/// thread's wake-up can come several slots late. Without the privilege (CAP_SYS_NICE or an
/// rtprio limit) the bench runs at normal priority and says so; the loop sleeps every slot, so
/// it cannot hold a core, and the kernel's real-time throttling bounds it anyway.
fn raise_bench_priority() -> bool {
    let param = libc::sched_param { sched_priority: 10 };
    // SAFETY: sched_setscheduler reads `param` only; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        tracing::info!("bench thread: real-time priority (SCHED_FIFO 10)");
        true
    } else {
        tracing::warn!(
            "bench thread: no real-time priority ({}); slots may miss their deadline when the cores are busy",
            std::io::Error::last_os_error()
        );
        false
    }
}

/// The bench thread: steps the worker, swaps policies between slots, hands batches on.
fn bench_thread(
    mut w: Worker,
    plan: BenchPlan,
    slot: Arc<PolicySlot>,
    hand_over: HandOver,
    stop: Arc<AtomicBool>,
    counters: Arc<BenchCounters>,
) -> Result<BenchEnd> {
    let mut m = RunMetrics::new(plan.target);
    let mut batcher = Batcher::new(plan.batch)?;
    let mut buf = Vec::new();
    let mut have = 0u64;
    let mut step = 0u64;
    if plan.realtime.is_some() {
        counters
            .realtime_priority
            .store(raise_bench_priority(), Ordering::Relaxed);
    }
    let mut clock = plan.realtime.map(SlotClock::start);
    let started = Instant::now();
    let publish = |step: u64, clock: &Option<SlotClock>| {
        counters.env_steps.store(step, Ordering::Relaxed);
        let wall = u64::try_from(started.elapsed().as_micros()).unwrap_or(u64::MAX);
        counters.wall_micros.store(wall, Ordering::Relaxed);
        if let Some(c) = clock {
            counters
                .missed_deadlines
                .store(c.missed_deadlines(), Ordering::Relaxed);
        }
    };
    while (plan.steps == 0 || step < plan.steps) && !stop.load(Ordering::Relaxed) {
        if let Some(c) = &clock {
            c.wait_for_slot();
        }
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
                && !hand_over.push(b)
            {
                return Ok(BenchEnd { metrics: m });
            }
        }
        if let Some(c) = &mut clock {
            c.slot_done();
        }
        if step.is_multiple_of(256) {
            publish(step, &clock);
        }
    }
    publish(step, &clock);
    if let Some(b) = batcher.flush(&m) {
        hand_over.push_last(b);
    }
    Ok(BenchEnd { metrics: m })
}

/// Refresh the status (file and metrics) when woken and every 250 ms, until `stop`.
async fn report_status(
    status: SharedStatus,
    mut upload: tokio::sync::watch::Receiver<concerto_client::UploadStatus>,
    bench: Arc<BenchCounters>,
    path: Option<PathBuf>,
    stop: Arc<AtomicBool>,
) {
    while !stop.load(Ordering::Relaxed) {
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_millis(250)) => {}
            r = upload.changed() => if r.is_err() { break },
        }
        let snapshot = {
            let mut st = status.lock().unwrap_or_else(|e| e.into_inner());
            st.update(&upload.borrow_and_update(), &bench);
            st.clone()
        };
        snapshot.write(&path);
    }
}

pub fn run(a: WorkerArgs) -> Result<()> {
    anyhow::ensure!(a.batch >= 1, "--batch must be at least 1");
    anyhow::ensure!(a.buffer_batches >= 1, "--buffer-batches must be at least 1");
    let mut a = a;
    if a.realtime {
        a.pace = BenchPace::Realtime;
    }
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
    let surplus = match a.pace {
        BenchPace::Learner => Surplus::Wait,
        BenchPace::Realtime => Surplus::DropOldest,
    };
    let poller = tokio::spawn(watch_policies(
        client.clone(),
        experiment.to_string(),
        spec.clone(),
        slot.clone(),
        wake.clone(),
        Duration::from_secs_f64(a.poll_secs.max(0.01)),
        stop.clone(),
    ));
    // The uploader drains this channel eagerly with the realtime pace (its own buffer decides
    // what is dropped); with the learner pace a small channel is the backpressure.
    let channel = match a.pace {
        BenchPace::Learner => 4,
        BenchPace::Realtime => 64,
    };
    let (btx, mut brx) = mpsc::channel::<Batch>(channel);
    let hand_over = HandOver::new(btx, surplus);
    let counters = Arc::new(BenchCounters {
        drops: hand_over.drops(),
        ..Default::default()
    });
    let bench = {
        let (slot, stop, counters) = (slot.clone(), stop.clone(), counters.clone());
        let plan = BenchPlan {
            steps: steps_to_fly(a.steps, run.spec.max_env_steps, reg.env_steps),
            batch: a.batch,
            realtime: (a.pace == BenchPace::Realtime).then_some(SLOT),
            target: paper::pid_rl_value(condition.name),
        };
        std::thread::Builder::new()
            .name("bench".into())
            .spawn(move || bench_thread(worker, plan, slot, hand_over, stop, counters))?
    };

    let status: SharedStatus = Arc::new(std::sync::Mutex::new(WorkerStatusFile {
        worker_id: reg.worker_id,
        worker_name: match &who {
            WorkerIdentity::Name(n) => Some(n.clone()),
            WorkerIdentity::Id(_) => None,
        },
        experiment: experiment.to_string(),
        pace: a.pace.name().into(),
        ..Default::default()
    }));
    let mut up = Uploader::new(
        connector.clone(),
        client,
        &reg,
        experiment.to_string(),
        who.clone(),
        UploadConfig {
            buffer_batches: a.buffer_batches,
            max_in_flight: a.max_in_flight,
            surplus,
            ..UploadConfig::default()
        },
    );
    let reporter = tokio::spawn(report_status(
        status.clone(),
        up.watch_status(),
        counters.clone(),
        a.status_file.clone(),
        stop.clone(),
    ));
    let metrics_server = match a.metrics {
        Some(addr) => {
            let l = tokio::net::TcpListener::bind(addr)
                .await
                .with_context(|| format!("--metrics {addr}"))?;
            let status = status.clone();
            let render =
                Arc::new(move || status.lock().unwrap_or_else(|e| e.into_inner()).render());
            Some(tokio::spawn(super::metrics::serve_registry(l, render)))
        }
        None => None,
    };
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
        .run(&mut brx, on_term, |_, latest| {
            if latest > slot.latest() {
                wake.notify_one();
            }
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
    let _ = reporter.await;
    if let Some(m) = metrics_server {
        m.abort();
    }
    uploaded.context("upload")?;
    let st = {
        let mut st = status.lock().unwrap_or_else(|e| e.into_inner());
        st.update(up.status(), &counters);
        st.upload.env_steps = end.metrics.env_steps;
        st.finished = true;
        st.clone()
    };
    st.write(&a.status_file);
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

/// This process's env steps: `--steps` (0 = no limit), and never past what the experiment's
/// `max_env_steps` leaves this worker id after the `counted` steps of its earlier processes (a
/// lone worker stops exactly there; with several, the learner's `finished` stops them).
fn steps_to_fly(steps: u64, max_env_steps: Option<u64>, counted: u64) -> u64 {
    match max_env_steps {
        Some(m) => {
            let left = m.saturating_sub(counted).max(1);
            if steps == 0 { left } else { steps.min(left) }
        }
        None => steps,
    }
}

fn worker_obs_dim(cfg: &RunConfig) -> usize {
    cfg.rollout.layout().obs_dim()
}
