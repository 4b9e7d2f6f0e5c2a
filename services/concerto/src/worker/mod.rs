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

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use concerto_client::{
    HandOver, PolicySlot, Surplus, UploadConfig, Uploader, WorkerIdentity, watch_policies,
};
use concerto_experiment::paper;
use concerto_policy::Batch;
use tokio::sync::mpsc;

mod args;
mod bench;
mod experiment_bench;
mod status;
mod summary;

pub use args::WorkerArgs;
use args::{BenchPace, SLOT};
use bench::{SlotPlan, bench_thread};
use experiment_bench::Bench;
use status::{BenchCounters, SharedStatus, WorkerStatusFile, report_status};
use summary::Flown;

/// Connect-and-register attempts before giving up on an unreachable learner (about 5 minutes).
const REGISTER_ATTEMPTS: u32 = 62;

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
    let host = gethostname::gethostname()
        .to_string_lossy()
        .trim()
        .to_string();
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
            crate::learner::terminated().await;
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
    let Bench {
        run,
        cfg,
        plan,
        worker,
    } = Bench::for_registration(&reg, experiment, a.params.as_deref(), a.condition)?;
    let (condition, params) = (&run.condition, &run.params);
    let spec = reg.actor_spec.clone();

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
        let slots = SlotPlan {
            steps: steps_to_fly(a.steps, run.spec.max_env_steps, reg.env_steps),
            batch: a.batch,
            realtime: (a.pace == BenchPace::Realtime).then_some(SLOT),
            target: paper::pid_rl_value(condition.name),
        };
        std::thread::Builder::new()
            .name("bench".into())
            .spawn(move || bench_thread(worker, slots, slot, hand_over, stop, counters))?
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
            Some(tokio::spawn(concerto_server::metrics::serve_registry(
                l, render,
            )))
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
        let own = Flown {
            experiment,
            client: up.client(),
            spec: &spec,
            cfg: &cfg,
            condition,
            params,
            bench: plan.first(),
            metrics: &end.metrics,
            wall_seconds: start.elapsed().as_secs_f64(),
        };
        own.write_summary(&out).await?;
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
