//! `concerto worker --learner URL --experiment ID`: a simulated bench feeding a remote learner.
//!
//! The bench loop (`Worker::step`) runs on its own std thread and never waits on the network inside a
//! slot: new policies are swapped in between slots (an atomic version check, then a mutex take), and
//! finished batches go to the async side through a bounded channel. The async side keeps every batch
//! until the learner acknowledges it (bounded: when `--buffer-batches` are unacknowledged the bench
//! thread waits between slots — backpressure — instead of dropping), reconnects with jittered
//! exponential backoff, and resends what is unacknowledged; the learner's (worker id, sequence) ledger
//! makes a resend count once.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use concerto_proto::v1;
use concerto_proto::v1::experiment_service_client::ExperimentServiceClient;
use concerto_proto::v1::learner_service_client::LearnerServiceClient;
use concerto_proto::v1::policy_service_client::PolicyServiceClient;
use concerto_rollout::{Worker, evaluate};
use concerto_sac::{ActorSpec, Policy};
use rand::Rng;
use serde::Serialize;
use tokio::sync::mpsc;
use tonic::transport::{Channel, Endpoint};

use super::run_config::RunConfig;
use super::run_metrics::RunMetrics;
use crate::args::ConditionArgs;
use crate::paper;

#[derive(Args, Debug)]
pub struct WorkerArgs {
    /// Learner URL, e.g. http://127.0.0.1:50051.
    #[arg(long)]
    pub learner: String,
    /// Experiment id (from `concerto experiment create`).
    #[arg(long)]
    pub experiment: String,
    #[arg(long, default_value_t = 0)]
    pub worker_id: u32,
    #[command(flatten)]
    pub condition: ConditionArgs,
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

const RPC_DEADLINE: Duration = Duration::from_secs(10);
const ACK_DEADLINE: Duration = Duration::from_secs(30);

/// A finished batch from the bench thread.
struct Outgoing {
    transitions: Vec<concerto_rollout::Transition>,
    version: u64,
    avg: f64,
    env_steps: u64,
}

/// What the bench thread reports at the end.
struct BenchEnd {
    metrics: RunMetrics,
}

/// Shared between the bench thread and the policy poller.
struct PolicySlot {
    latest: AtomicU64,
    policy: Mutex<Option<(Policy, u64)>>,
}

#[derive(Debug, Default, Clone, Serialize)]
struct WorkerStatusFile {
    worker_id: u32,
    experiment: String,
    acked_transitions: u64,
    acked_batches: u64,
    last_acked_sequence: u64,
    last_sent_sequence: u64,
    pending_batches: usize,
    rejected_batches: u64,
    duplicate_acks: u64,
    reconnects: u64,
    policy_version: u64,
    latest_version_seen: u64,
    /// Over the second half of the acknowledgements: the largest (latest − version that produced the batch).
    max_version_lag: u64,
    env_steps: u64,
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

fn endpoint(url: &str) -> Result<Endpoint> {
    Ok(Endpoint::from_shared(url.to_string())
        .with_context(|| format!("bad learner URL `{url}`"))?
        .connect_timeout(Duration::from_secs(3))
        .timeout(RPC_DEADLINE)
        .tcp_nodelay(true)
        .http2_keep_alive_interval(Duration::from_secs(10))
        .keep_alive_timeout(Duration::from_secs(10)))
}

fn req<T>(m: T, d: Duration) -> tonic::Request<T> {
    let mut r = tonic::Request::new(m);
    r.set_timeout(d);
    r
}

fn backoff(attempt: u32) -> Duration {
    let base = 100.0 * 2f64.powi(attempt.min(6) as i32);
    let jitter = rand::rng().random_range(0.5..1.5);
    Duration::from_millis((base.min(5000.0) * jitter) as u64)
}

async fn register(ch: &Channel, a: &WorkerArgs) -> Result<v1::RegisterResponse, tonic::Status> {
    let mut c = LearnerServiceClient::new(ch.clone());
    Ok(c.register(req(
        v1::RegisterRequest {
            experiment_id: a.experiment.clone(),
            worker_id: a.worker_id,
        },
        RPC_DEADLINE,
    ))
    .await?
    .into_inner())
}

async fn fetch_policy(ch: &Channel, exp: &str, version: u64) -> Result<(u64, Vec<f32>)> {
    let mut c = PolicyServiceClient::new(ch.clone());
    let mut s = c
        .get_policy(req(
            v1::GetPolicyRequest {
                experiment_id: exp.to_string(),
                version,
            },
            RPC_DEADLINE,
        ))
        .await?
        .into_inner();
    let mut w = Vec::new();
    let mut got_version = version;
    let mut total = None;
    while let Some(chunk) = tokio::time::timeout(RPC_DEADLINE, s.message())
        .await
        .context("policy download timed out")??
    {
        if chunk.offset != w.len() as u64 {
            bail!(
                "policy chunk at offset {} after {} floats",
                chunk.offset,
                w.len()
            );
        }
        got_version = chunk.version;
        total = Some(chunk.total);
        w.extend_from_slice(&chunk.weights);
    }
    if total != Some(w.len() as u64) {
        bail!(
            "policy download incomplete: {} of {:?} floats",
            w.len(),
            total
        );
    }
    Ok((got_version, w))
}

/// Keep the local policy at the learner's latest version.
async fn poll_policies(
    ch: Channel,
    exp: String,
    spec: ActorSpec,
    slot: Arc<PolicySlot>,
    notify: Arc<tokio::sync::Notify>,
    period: Duration,
    stop: Arc<AtomicBool>,
) {
    let mut have = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let mut c = PolicyServiceClient::new(ch.clone());
        let latest = c
            .latest_version(req(
                v1::LatestVersionRequest {
                    experiment_id: exp.clone(),
                },
                RPC_DEADLINE,
            ))
            .await
            .map(|r| r.into_inner().version);
        if let Ok(v) = latest
            && v > have
        {
            match fetch_policy(&ch, &exp, v).await {
                Ok((v, w)) => match Policy::from_weights(&spec, &w) {
                    Ok(p) => {
                        have = v;
                        *slot.policy.lock().unwrap_or_else(|e| e.into_inner()) = Some((p, v));
                        slot.latest.store(v, Ordering::Release);
                        tracing::debug!(version = v, "policy fetched");
                    }
                    Err(e) => tracing::warn!("policy {v} rejected: {e}"),
                },
                Err(e) => tracing::debug!("policy fetch failed: {e:#}"),
            }
            continue;
        }
        tokio::select! {
            _ = tokio::time::sleep(period) => {},
            _ = notify.notified() => {},
        }
    }
}

/// The bench thread: steps the worker, swaps policies between slots, hands batches on.
#[allow(clippy::too_many_arguments)]
fn bench_thread(
    mut w: Worker,
    steps: u64,
    batch: usize,
    slot: Arc<PolicySlot>,
    tx: mpsc::Sender<Outgoing>,
    stop: Arc<AtomicBool>,
    target: Option<f64>,
    env_steps: Arc<AtomicU64>,
) -> Result<BenchEnd> {
    let mut m = RunMetrics::new(target);
    let mut buf = Vec::new();
    let mut pending: Vec<concerto_rollout::Transition> = Vec::with_capacity(batch);
    let mut have = 0u64;
    let mut step = 0u64;
    let flush = |pending: &mut Vec<concerto_rollout::Transition>, m: &RunMetrics| -> bool {
        if pending.is_empty() {
            return true;
        }
        let version = pending[0].policy_version;
        let o = Outgoing {
            transitions: std::mem::take(pending),
            version,
            avg: m.avg().unwrap_or(f64::NAN),
            env_steps: m.env_steps,
        };
        tx.blocking_send(o).is_ok()
    };
    while (steps == 0 || step < steps) && !stop.load(Ordering::Relaxed) {
        // Between slots: swap in a newer policy if one arrived.
        if slot.latest.load(Ordering::Acquire) > have
            && let Some((p, v)) = slot.policy.lock().unwrap_or_else(|e| e.into_inner()).take()
        {
            w.set_policy(p, v);
            have = v;
        }
        let report = w.step(&mut buf)?;
        m.record(&report);
        step += 1;
        for t in buf.drain(..) {
            if pending
                .first()
                .is_some_and(|p| p.policy_version != t.policy_version)
                && !flush(&mut pending, &m)
            {
                return Ok(BenchEnd { metrics: m });
            }
            pending.push(t);
        }
        if pending.len() >= batch && !flush(&mut pending, &m) {
            return Ok(BenchEnd { metrics: m });
        }
        if step.is_multiple_of(1024) {
            env_steps.store(step, Ordering::Relaxed);
        }
    }
    env_steps.store(step, Ordering::Relaxed);
    flush(&mut pending, &m);
    Ok(BenchEnd { metrics: m })
}

/// The summary.json of a bounded run (same 14 keys as `concerto train`).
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

pub fn run(a: WorkerArgs) -> Result<()> {
    anyhow::ensure!(a.batch >= 1, "--batch must be at least 1");
    anyhow::ensure!(a.buffer_batches >= 1, "--buffer-batches must be at least 1");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    rt.block_on(run_async(a))
}

async fn run_async(a: WorkerArgs) -> Result<()> {
    let (condition, params, realism) = a.condition.resolve()?;
    let ep = endpoint(&a.learner)?;
    let start = Instant::now();
    // Connect and register (with backoff: the learner may be starting or restoring).
    let mut attempt = 0;
    let (ch, reg) = loop {
        match ep.connect().await {
            Ok(ch) => match register(&ch, &a).await {
                Ok(r) => break (ch, r),
                Err(s)
                    if s.code() == tonic::Code::NotFound
                        || s.code() == tonic::Code::InvalidArgument =>
                {
                    bail!("learner refused registration: {}", s.message())
                }
                Err(s) => tracing::info!("register failed ({}), retrying", s.message()),
            },
            Err(e) => tracing::info!("cannot connect to {} ({e}), retrying", a.learner),
        }
        if attempt > 60 {
            bail!("learner {} unreachable", a.learner);
        }
        tokio::time::sleep(backoff(attempt)).await;
        attempt += 1;
    };
    if reg.condition != condition.name.to_string() {
        bail!(
            "this worker flies `{}` but experiment `{}` trains on `{}` (pass --condition {})",
            condition.name,
            a.experiment,
            reg.condition,
            reg.condition
        );
    }
    let cfg: RunConfig = serde_json::from_str(&reg.run_config_json)
        .context("learner sent an unreadable run configuration")?;
    let spec: ActorSpec = serde_json::from_str(&reg.actor_spec_json)
        .context("learner sent an unreadable actor spec")?;
    let worker = Worker::new(
        a.worker_id,
        &cfg.rollout,
        &condition,
        &params,
        &realism,
        cfg.sac.seed,
    )?;
    if worker_obs_dim(&cfg) != reg.obs_dim as usize {
        bail!(
            "observation size {} differs from the learner's {}",
            worker_obs_dim(&cfg),
            reg.obs_dim
        );
    }

    let slot = Arc::new(PolicySlot {
        latest: AtomicU64::new(0),
        policy: Mutex::new(None),
    });
    // The bench starts with a policy, as in the embedded run (without one no transition is made).
    let t0 = Instant::now();
    loop {
        match fetch_policy(&ch, &a.experiment, 0).await {
            Ok((v, w)) => {
                *slot.policy.lock().unwrap_or_else(|e| e.into_inner()) =
                    Some((Policy::from_weights(&spec, &w)?, v));
                slot.latest.store(v, Ordering::Release);
                break;
            }
            Err(e) if t0.elapsed() > Duration::from_secs(60) => {
                bail!("no policy from the learner: {e:#}")
            }
            Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
        }
    }
    let stop = Arc::new(AtomicBool::new(false));
    let notify = Arc::new(tokio::sync::Notify::new());
    let poller = tokio::spawn(poll_policies(
        ch.clone(),
        a.experiment.clone(),
        spec.clone(),
        slot.clone(),
        notify.clone(),
        Duration::from_secs_f64(a.poll_secs.max(0.01)),
        stop.clone(),
    ));
    let (btx, mut brx) = mpsc::channel::<Outgoing>(4);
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
        worker_id: a.worker_id,
        experiment: a.experiment.clone(),
        acked_transitions: reg.accepted_transitions,
        last_acked_sequence: reg.last_sequence,
        last_sent_sequence: reg.last_sequence,
        ..Default::default()
    };
    let mut next_seq = reg.last_sequence + 1;
    let mut pending: VecDeque<v1::TransitionBatch> = VecDeque::new();
    let mut bench_done = false;
    let mut term = Box::pin(super::learner::terminated());
    let mut lags: Vec<u64> = Vec::new();
    let mut attempt = 0u32;
    let mut ch = ch;
    let mut first = true;
    'outer: loop {
        if !first {
            // (Re)connect and learn what the learner already has.
            // While the learner is away, keep taking batches into the bounded buffer.
            let until = tokio::time::Instant::now() + backoff(attempt);
            loop {
                let can_take = !bench_done && pending.len() < a.buffer_batches;
                tokio::select! {
                    _ = tokio::time::sleep_until(until) => break,
                    o = brx.recv(), if can_take => match o {
                        Some(o) => {
                            let b = concerto_proto::batch_from_transitions(&a.experiment, a.worker_id, next_seq, o.version, &o.transitions, o.avg, o.env_steps);
                            next_seq += 1;
                            st.last_sent_sequence = b.sequence;
                            pending.push_back(b);
                        }
                        None => bench_done = true,
                    },
                    _ = &mut term => { stop.store(true, Ordering::Relaxed); break 'outer; }
                }
            }
            attempt += 1;
            st.reconnects += 1;
            let Ok(c) = ep.connect().await else { continue };
            match register(&c, &a).await {
                Ok(r) => {
                    while pending
                        .front()
                        .is_some_and(|b| b.sequence <= r.last_sequence)
                    {
                        pending.pop_front();
                    }
                    st.acked_transitions = r.accepted_transitions;
                    st.last_acked_sequence = r.last_sequence;
                    next_seq = next_seq.max(r.last_sequence + 1);
                    ch = c;
                    tracing::info!(resend = pending.len(), "reconnected");
                }
                Err(s) => {
                    tracing::info!("register failed: {}", s.message());
                    continue;
                }
            }
        }
        first = false;
        let mut client = LearnerServiceClient::new(ch.clone())
            .max_decoding_message_size(64 << 20)
            .max_encoding_message_size(64 << 20);
        let (otx, orx) = mpsc::channel::<v1::TransitionBatch>(64);
        // Resend everything unacknowledged first, in order.
        let mut in_flight = 0usize;
        let resend: Vec<_> = pending.iter().cloned().collect();
        let call = tokio::spawn(async move {
            client
                .push_stream(tokio_stream::wrappers::ReceiverStream::new(orx))
                .await
        });
        for b in resend {
            if otx.send(b).await.is_err() {
                continue 'outer;
            }
            in_flight += 1;
        }
        let mut acks = match tokio::time::timeout(RPC_DEADLINE, call).await {
            Ok(Ok(Ok(r))) => r.into_inner(),
            Ok(Ok(Err(s))) => {
                tracing::info!("push stream refused: {}", s.message());
                continue 'outer;
            }
            _ => continue 'outer,
        };
        loop {
            if bench_done && pending.is_empty() {
                break 'outer;
            }
            let can_take =
                !bench_done && pending.len() < a.max_in_flight.max(1).min(a.buffer_batches);
            let ack_wait = async {
                if in_flight == 0 {
                    std::future::pending::<()>().await;
                }
                tokio::time::timeout(ACK_DEADLINE, acks.message()).await
            };
            tokio::select! {
                o = brx.recv(), if can_take => match o {
                    Some(o) => {
                        let b = concerto_proto::batch_from_transitions(&a.experiment, a.worker_id, next_seq, o.version, &o.transitions, o.avg, o.env_steps);
                        next_seq += 1;
                        st.last_sent_sequence = b.sequence;
                        st.env_steps = o.env_steps;
                        pending.push_back(b.clone());
                        if otx.send(b).await.is_err() { continue 'outer; }
                        in_flight += 1;
                    }
                    None => bench_done = true,
                },
                r = ack_wait => match r {
                    Ok(Ok(Some(ack))) => {
                        in_flight = in_flight.saturating_sub(1);
                        attempt = 0;
                        let Some(front) = pending.front() else { continue };
                        if front.sequence != ack.sequence {
                            tracing::warn!(expected = front.sequence, got = ack.sequence, "out-of-order acknowledgement; reconnecting");
                            continue 'outer;
                        }
                        let b = pending.pop_front();
                        if ack.duplicate { st.duplicate_acks += 1; }
                        st.acked_transitions = ack.worker_accepted_transitions;
                        st.acked_batches += 1;
                        st.last_acked_sequence = ack.sequence;
                        st.latest_version_seen = st.latest_version_seen.max(ack.latest_version);
                        if let Some(b) = b {
                            st.policy_version = b.policy_version;
                            if b.policy_version > 0 {
                                lags.push(ack.latest_version.saturating_sub(b.policy_version));
                            }
                        }
                        if ack.latest_version > slot.latest.load(Ordering::Relaxed) { notify.notify_one(); }
                        st.pending_batches = pending.len();
                        st.max_version_lag = lags[lags.len() / 2..].iter().copied().max().unwrap_or(0);
                        write_status(&a.status_file, &st);
                    }
                    Ok(Ok(None)) => continue 'outer,
                    Ok(Err(s)) => {
                        if s.code() == tonic::Code::InvalidArgument {
                            // The learner refused the first unacknowledged batch; nothing of it was stored.
                            tracing::error!("batch rejected: {}", s.message());
                            pending.pop_front();
                            st.rejected_batches += 1;
                        } else {
                            tracing::info!("push stream ended: {}", s.message());
                        }
                        continue 'outer;
                    }
                    Err(_) => { tracing::info!("no acknowledgement within the deadline; reconnecting"); continue 'outer; }
                },
                _ = &mut term => {
                    stop.store(true, Ordering::Relaxed);
                    // Let the bench thread finish its batch, then flush for a bounded time.
                    tracing::info!("SIGTERM: flushing");
                    let deadline = Instant::now() + Duration::from_secs(5);
                    while let Ok(Some(o)) = tokio::time::timeout_at(deadline.into(), brx.recv()).await {
                        let b = concerto_proto::batch_from_transitions(&a.experiment, a.worker_id, next_seq, o.version, &o.transitions, o.avg, o.env_steps);
                        next_seq += 1;
                        pending.push_back(b.clone());
                        let _ = otx.send(b).await;
                    }
                    while !pending.is_empty() && Instant::now() < deadline {
                        match tokio::time::timeout_at(deadline.into(), acks.message()).await {
                            Ok(Ok(Some(ack))) => {
                                if pending.front().is_some_and(|f| f.sequence == ack.sequence) { pending.pop_front(); }
                                st.acked_transitions = ack.worker_accepted_transitions;
                                st.last_acked_sequence = ack.sequence;
                            }
                            _ => break,
                        }
                    }
                    break 'outer;
                }
            }
        }
    }
    stop.store(true, Ordering::Relaxed);
    st.pending_batches = pending.len();
    drop(brx);
    let end = bench
        .join()
        .map_err(|_| anyhow::anyhow!("bench thread panicked"))??;
    poller.abort();
    st.env_steps = end.metrics.env_steps;
    st.finished = true;
    write_status(&a.status_file, &st);
    println!("{}", serde_json::to_string(&st)?);
    if let Some(out) = &a.out {
        std::fs::create_dir_all(out)?;
        let mut c = ExperimentServiceClient::new(ch.clone());
        let status = c
            .get_experiment(req(
                v1::GetExperimentRequest {
                    experiment_id: a.experiment.clone(),
                },
                RPC_DEADLINE,
            ))
            .await
            .map(|r| r.into_inner());
        let updates = status.as_ref().map_or(0, |s| s.learner_step);
        let eval = match fetch_policy(&ch, &a.experiment, 0).await {
            Ok((_, w)) => {
                let p = Policy::from_weights(&spec, &w)?;
                evaluate(&p, &cfg.rollout, &condition, &params, &realism, 4000)?.avg_reward
            }
            Err(_) => None,
        };
        let wall = start.elapsed().as_secs_f64();
        let m = &end.metrics;
        let s = Summary {
            best_avg_reward: m.best_avg,
            final_avg_reward: m.avg(),
            eval_avg_reward: eval,
            steps_to_paper_target: m.steps_to_target,
            first500_mean_abs_error_deg: m.first500(),
            last500_mean_abs_error_deg: m.last500(),
            damage_events: m.damage_events,
            terminations: m.terminations,
            env_steps: m.env_steps,
            updates,
            wall_seconds: wall,
            updates_per_second: updates as f64 / wall,
            seed: cfg.sac.seed,
            condition: condition.name.to_string(),
        };
        std::fs::write(out.join("summary.json"), serde_json::to_vec_pretty(&s)?)?;
    }
    Ok(())
}

fn worker_obs_dim(cfg: &RunConfig) -> usize {
    cfg.rollout.layout().obs_dim()
}
