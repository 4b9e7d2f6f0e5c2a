//! One experiment flown to its end: register, build the bench from the learner's spec, fly it on
//! its own thread, upload what it makes, and write the status and summary.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use concerto_client::{
    HandOver, PolicySlot, Surplus, UploadConfig, Uploader, WorkerIdentity, watch_policies,
};
use concerto_experiment::paper;
use concerto_policy::Batch;
use tokio::sync::mpsc;

use crate::bench::{SlotPlan, bench_thread};
use crate::error::Result;
use crate::experiment_bench::Bench;
use crate::status::{BenchCounters, SharedStatus, WorkerStatusFile, report_status};
use crate::summary::Flown;
use crate::{BenchPace, Flight, REGISTER_ATTEMPTS, Render, SLOT, WorkerConfig, WorkerError};

/// Fly experiment `experiment` until its end (`max_env_steps`), `--steps`, or SIGTERM (`term`).
pub(crate) async fn run_experiment(
    a: &WorkerConfig,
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
        .map_err(|source| WorkerError::Learner {
            learner: a.learner.clone(),
            who: who.to_string(),
            source,
        })?;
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
                return Err(WorkerError::NoPolicy(e));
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
    let metrics_server = match &a.metrics {
        Some(m) => {
            let l = tokio::net::TcpListener::bind(m.addr)
                .await
                .map_err(|source| WorkerError::Bind {
                    addr: m.addr,
                    source,
                })?;
            let status = status.clone();
            let render: Render =
                Arc::new(move || status.lock().unwrap_or_else(|e| e.into_inner()).render());
            Some((m.serve)(l, render))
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
    let end = bench.join().map_err(|_| WorkerError::BenchPanicked)??;
    poller.abort();
    let _ = reporter.await;
    if let Some(m) = metrics_server {
        m.abort();
    }
    uploaded.map_err(WorkerError::Upload)?;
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
        let out = if a.flight == Flight::Farm {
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
