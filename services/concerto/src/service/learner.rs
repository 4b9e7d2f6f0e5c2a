//! `concerto learner --listen ADDR --data DIR [--metrics ADDR]`: the gRPC learner. Experiment,
//! learner and policy services over the experiments' threads (`core.rs`), `grpc.health.v1` (NOT_SERVING
//! while restoring) and server reflection. Checkpoints every `--checkpoint-secs` and on SIGTERM.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, RwLock};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use concerto_proto::v1;
use concerto_proto::v1::experiment_service_server::{ExperimentService, ExperimentServiceServer};
use concerto_proto::v1::learner_service_server::{LearnerService, LearnerServiceServer};
use concerto_proto::v1::policy_service_server::{PolicyService, PolicyServiceServer};
use tokio::sync::{mpsc, oneshot};
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::service::interceptor::InterceptedService;
use tonic::{Request, Response, Status, Streaming};

use super::auth::RequireToken;
use super::core::{self, Cmd, Experiment, Options};
use super::metrics::{self, Metrics};

#[derive(Args, Debug, Clone)]
pub struct LearnerArgs {
    /// gRPC listen address.
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Data directory: experiments, their policy stores, checkpoints and write-ahead logs.
    #[arg(long)]
    pub data: PathBuf,
    /// Prometheus text endpoint address (off if not given).
    #[arg(long)]
    pub metrics: Option<SocketAddr>,
    /// Seconds between checkpoints (also written on SIGTERM / Ctrl-C).
    #[arg(long, default_value_t = 60.0)]
    pub checkpoint_secs: f64,
    /// Do not write the write-ahead log (a kill -9 then loses what was acknowledged since the last checkpoint).
    #[arg(long)]
    pub no_wal: bool,
    /// PEM certificate (chain) to serve TLS with; clients then use https:// and --tls-ca.
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// File whose first line is the bearer token every call must carry (health and reflection
    /// excepted); a call without it is answered UNAUTHENTICATED.
    #[arg(long)]
    pub token_file: Option<PathBuf>,
}

/// How long a handler waits for an experiment thread before answering UNAVAILABLE.
const CORE_DEADLINE: Duration = Duration::from_secs(30);
/// Floats per policy chunk (256 KiB, far under the 4 MiB message limit).
const CHUNK_FLOATS: usize = 65_536;
/// Largest batch message accepted (bytes).
pub const MAX_MESSAGE: usize = 64 << 20;

pub struct State {
    pub data: PathBuf,
    pub opts: Options,
    pub metrics: Arc<Metrics>,
    pub experiments: RwLock<HashMap<String, Arc<Experiment>>>,
    pub ready: AtomicBool,
}

impl State {
    fn get(&self, id: &str) -> Result<Arc<Experiment>, Status> {
        if !self.ready.load(Ordering::Acquire) {
            return Err(Status::unavailable(
                "the learner is restoring its checkpoints; retry shortly",
            ));
        }
        if id.is_empty() {
            return Err(Status::invalid_argument("experiment_id is empty"));
        }
        let map = self.experiments.read().unwrap_or_else(|e| e.into_inner());
        map.get(id)
            .cloned()
            .ok_or_else(|| Status::not_found(format!("no experiment `{id}` on this learner")))
    }
}

type Reply = Result<v1::PushAck, Status>;

/// Batches of one push stream in flight at the experiment thread.
const PIPELINE: usize = 4;

/// Give a batch to the experiment thread; its reply arrives on `reply`. On failure the error is
/// sent there and `false` returned.
async fn hand_over(
    exp: &Experiment,
    b: v1::TransitionBatch,
    reply: oneshot::Sender<Reply>,
) -> bool {
    match tokio::time::timeout(CORE_DEADLINE, exp.tx.reserve()).await {
        Ok(Ok(slot)) => {
            slot.send(Cmd::Ingest(Box::new(b), reply));
            true
        }
        Ok(Err(_)) => {
            let _ = reply.send(Err(Status::unavailable("experiment is shutting down")));
            false
        }
        Err(_) => {
            let _ = reply.send(Err(Status::unavailable(
                "learner busy: batch not taken within 30 s; resend",
            )));
            false
        }
    }
}

async fn ingest(exp: &Experiment, b: v1::TransitionBatch) -> Result<v1::PushAck, Status> {
    let (tx, rx) = oneshot::channel();
    let work = async {
        exp.tx
            .send(Cmd::Ingest(Box::new(b), tx))
            .await
            .map_err(|_| Status::unavailable("experiment is shutting down"))?;
        rx.await
            .map_err(|_| Status::internal("experiment thread dropped the batch"))?
    };
    tokio::time::timeout(CORE_DEADLINE, work)
        .await
        .map_err(|_| Status::unavailable("learner busy: batch not taken within 30 s; resend"))?
}

pub struct Svc(pub Arc<State>);

#[tonic::async_trait]
impl ExperimentService for Svc {
    #[tracing::instrument(skip_all, fields(id = %r.get_ref().experiment_id))]
    async fn create_experiment(
        &self,
        r: Request<v1::CreateExperimentRequest>,
    ) -> Result<Response<v1::CreateExperimentResponse>, Status> {
        let st = &self.0;
        if !st.ready.load(Ordering::Acquire) {
            return Err(Status::unavailable(
                "the learner is restoring its checkpoints; retry shortly",
            ));
        }
        let req = r.into_inner();
        let spec = req
            .spec
            .ok_or_else(|| Status::invalid_argument("spec is missing"))?;
        let cond: concerto_plant::NamedCondition = spec.condition.parse().map_err(|e| {
            Status::invalid_argument(format!("condition `{}`: {e}", spec.condition))
        })?;
        if cond.condition().is_none() {
            return Err(Status::invalid_argument(
                "custom conditions are not supported by experiments; use a Table 1 condition",
            ));
        }
        let id = if req.experiment_id.is_empty() {
            format!(
                "{}-seed{}-{}",
                spec.condition,
                spec.seed,
                std::process::id() as u64 ^ now_millis()
            )
        } else {
            req.experiment_id.clone()
        };
        if !id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            || id.len() > 128
        {
            return Err(Status::invalid_argument(format!(
                "experiment id `{id}`: use at most 128 of [A-Za-z0-9_-]"
            )));
        }
        if let Some(e) = st
            .experiments
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(&id)
        {
            if e.spec == spec {
                return Ok(Response::new(v1::CreateExperimentResponse {
                    experiment_id: id,
                }));
            }
            return Err(Status::already_exists(format!(
                "experiment `{id}` exists with another spec"
            )));
        }
        // Validate the spec before anything is written.
        let probe = tempdir_for(&st.data).map_err(|e| Status::internal(format!("{e:#}")))?;
        core::run_config(&spec, &probe).map_err(|e| Status::invalid_argument(format!("{e:#}")))?;
        let _ = std::fs::remove_dir_all(&probe);
        let dir = core::experiment_dir(&st.data, &id);
        let (st2, id2, spec2) = (st.clone(), id.clone(), spec.clone());
        let exp = tokio::task::spawn_blocking(move || {
            std::fs::create_dir_all(&dir)?;
            std::fs::write(
                dir.join("experiment.json"),
                serde_json::to_vec_pretty(&core::spec_json(&spec2))?,
            )?;
            core::start(&id2, spec2, &dir, &st2.opts, st2.metrics.clone())
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))?
        .map_err(|e| Status::internal(format!("cannot create experiment: {e:#}")))?;
        st.experiments
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id.clone(), exp);
        tracing::info!(experiment = %id, "experiment created");
        Ok(Response::new(v1::CreateExperimentResponse {
            experiment_id: id,
        }))
    }

    #[tracing::instrument(skip_all, fields(id = %r.get_ref().experiment_id))]
    async fn get_experiment(
        &self,
        r: Request<v1::GetExperimentRequest>,
    ) -> Result<Response<v1::ExperimentStatus>, Status> {
        let exp = self.0.get(&r.get_ref().experiment_id)?;
        let s = exp
            .snapshot
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        let workers = s
            .ledger
            .workers
            .iter()
            .map(|(&w, e)| {
                let rep = s.reports.get(&w).copied().unwrap_or_default();
                v1::WorkerStatus {
                    worker_id: w,
                    last_sequence: e.last_sequence,
                    accepted_transitions: e.accepted,
                    avg_reward: rep.avg_reward.unwrap_or(f64::NAN),
                    policy_version: rep.policy_version,
                }
            })
            .collect();
        Ok(Response::new(v1::ExperimentStatus {
            experiment_id: exp.id.clone(),
            spec: Some(exp.spec.clone()),
            learner_step: s.learner_step,
            policy_version: s.policy_version,
            replay_size: s.replay_size,
            transitions_accepted: s.accepted,
            best_avg_reward: s.best_avg_reward.unwrap_or(f64::NAN),
            current_avg_reward: s.current_avg_reward.unwrap_or(f64::NAN),
            updates: s.learner_step,
            workers,
            run_config_json: exp.run_config_json.clone(),
        }))
    }
}

fn now_millis() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
        % 1_000_000
}

fn tempdir_for(data: &std::path::Path) -> Result<PathBuf> {
    let p = data
        .join("tmp")
        .join(format!("probe-{}-{}", std::process::id(), now_millis()));
    std::fs::create_dir_all(&p)?;
    Ok(p)
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl LearnerService for Svc {
    #[tracing::instrument(skip_all, fields(id = %r.get_ref().experiment_id, worker = r.get_ref().worker_id))]
    async fn register(
        &self,
        r: Request<v1::RegisterRequest>,
    ) -> Result<Response<v1::RegisterResponse>, Status> {
        let req = r.into_inner();
        let exp = self.0.get(&req.experiment_id)?;
        let s = exp
            .snapshot
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        let e = s.ledger.entry(req.worker_id);
        tracing::info!(experiment = %exp.id, worker = req.worker_id, last_sequence = e.last_sequence, "worker registered");
        Ok(Response::new(v1::RegisterResponse {
            run_config_json: exp.run_config_json.clone(),
            actor_spec_json: exp.actor_spec_json.clone(),
            obs_dim: exp.obs_dim as u32,
            act_dim: 4,
            last_sequence: e.last_sequence,
            accepted_transitions: e.accepted,
            latest_version: *exp.version.borrow(),
            condition: exp.spec.condition.clone(),
        }))
    }

    #[tracing::instrument(skip_all, fields(id = %r.get_ref().experiment_id, worker = r.get_ref().worker_id, seq = r.get_ref().sequence))]
    async fn push(&self, r: Request<v1::TransitionBatch>) -> Result<Response<v1::PushAck>, Status> {
        let b = r.into_inner();
        let exp = self.0.get(&b.experiment_id)?;
        Ok(Response::new(ingest(&exp, b).await?))
    }

    type PushStreamStream = BoxStream<v1::PushAck>;

    #[tracing::instrument(skip_all)]
    async fn push_stream(
        &self,
        r: Request<Streaming<v1::TransitionBatch>>,
    ) -> Result<Response<Self::PushStreamStream>, Status> {
        let mut inbound = r.into_inner();
        let st = self.0.clone();
        let (tx, rx) = mpsc::channel::<Result<v1::PushAck, Status>>(64);
        // Up to PIPELINE batches of one stream are with the experiment thread at once, so decoding
        // the next batch overlaps with storing this one; acknowledgements leave in arrival order.
        let (pending_tx, mut pending_rx) = mpsc::channel::<oneshot::Receiver<Reply>>(PIPELINE);
        tokio::spawn(async move {
            let mut exp: Option<Arc<Experiment>> = None;
            loop {
                let msg = match inbound.message().await {
                    Ok(Some(m)) => m,
                    Ok(None) => return,
                    Err(e) => {
                        tracing::debug!("push stream ended: {e}");
                        return;
                    }
                };
                let (reply_tx, reply_rx) = oneshot::channel();
                let e = match &exp {
                    Some(e) if e.id == msg.experiment_id => Ok(e.clone()),
                    _ => st
                        .get(&msg.experiment_id)
                        .inspect(|e| exp = Some(e.clone())),
                };
                let handed = match e {
                    Ok(e) => hand_over(&e, msg, reply_tx).await,
                    Err(s) => {
                        let _ = reply_tx.send(Err(s));
                        false
                    }
                };
                if pending_tx.send(reply_rx).await.is_err() || !handed {
                    return;
                }
            }
        });
        tokio::spawn(async move {
            while let Some(reply) = pending_rx.recv().await {
                let r = match tokio::time::timeout(CORE_DEADLINE, reply).await {
                    Ok(Ok(r)) => r,
                    Ok(Err(_)) => Err(Status::internal("experiment thread dropped the batch")),
                    Err(_) => Err(Status::unavailable(
                        "learner busy: batch not stored within 30 s; resend",
                    )),
                };
                let fatal = r.is_err();
                if tx.send(r).await.is_err() || fatal {
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}

#[tonic::async_trait]
impl PolicyService for Svc {
    async fn latest_version(
        &self,
        r: Request<v1::LatestVersionRequest>,
    ) -> Result<Response<v1::LatestVersionResponse>, Status> {
        let exp = self.0.get(&r.get_ref().experiment_id)?;
        Ok(Response::new(v1::LatestVersionResponse {
            version: *exp.version.borrow(),
        }))
    }

    type GetPolicyStream = BoxStream<v1::PolicyChunk>;

    #[tracing::instrument(skip_all, fields(id = %r.get_ref().experiment_id, version = r.get_ref().version))]
    async fn get_policy(
        &self,
        r: Request<v1::GetPolicyRequest>,
    ) -> Result<Response<Self::GetPolicyStream>, Status> {
        let req = r.into_inner();
        let exp = self.0.get(&req.experiment_id)?;
        let version = if req.version == 0 {
            *exp.version.borrow()
        } else {
            req.version
        };
        if version == 0 {
            return Err(Status::not_found("no policy version published yet"));
        }
        let store = exp.store.clone();
        let (w, lineage) =
            tokio::task::spawn_blocking(move || -> Result<_, concerto_store::StoreError> {
                Ok((
                    store.weights(version)?,
                    store.meta::<serde_json::Value>(version)?,
                ))
            })
            .await
            .map_err(|e| Status::internal(e.to_string()))?
            .map_err(|e| Status::internal(e.to_string()))?;
        let w = w.ok_or_else(|| {
            Status::not_found(format!("policy version {version} is not in the store"))
        })?;
        let lineage_json = lineage.map(|l| l.to_string()).unwrap_or_default();
        let total = w.len() as u64;
        let mut chunks = Vec::with_capacity(w.len() / CHUNK_FLOATS + 1);
        for (i, c) in w.chunks(CHUNK_FLOATS).enumerate() {
            chunks.push(Ok(v1::PolicyChunk {
                version,
                total,
                offset: (i * CHUNK_FLOATS) as u64,
                weights: c.to_vec(),
                lineage_json: if i == 0 {
                    lineage_json.clone()
                } else {
                    String::new()
                },
            }));
        }
        Ok(Response::new(Box::pin(tokio_stream::iter(chunks))))
    }

    type WatchPolicyStream = BoxStream<v1::PolicyVersion>;

    async fn watch_policy(
        &self,
        r: Request<v1::WatchPolicyRequest>,
    ) -> Result<Response<Self::WatchPolicyStream>, Status> {
        let req = r.into_inner();
        let exp = self.0.get(&req.experiment_id)?;
        let mut rx = exp.version.clone();
        let (tx, out) = mpsc::channel(4);
        let mut after = req.after_version;
        tokio::spawn(async move {
            loop {
                let v = *rx.borrow_and_update();
                if v > after || (after == 0 && v > 0) {
                    after = v;
                    if tx.send(Ok(v1::PolicyVersion { version: v })).await.is_err() {
                        return;
                    }
                }
                tokio::select! {
                    c = rx.changed() => if c.is_err() { return },
                    _ = tx.closed() => return,
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(out))))
    }
}

/// Open every experiment found under DATA/experiments (checkpoint + write-ahead log).
fn restore_all(st: &State) -> Result<()> {
    let root = st.data.join("experiments");
    if !root.exists() {
        return Ok(());
    }
    for e in std::fs::read_dir(&root)? {
        let dir = e?.path();
        let spec_path = dir.join("experiment.json");
        if !spec_path.exists() {
            continue;
        }
        let id = dir
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&spec_path)?)
            .with_context(|| format!("{}", spec_path.display()))?;
        let exp = core::start(
            &id,
            core::spec_from_json(&v),
            &dir,
            &st.opts,
            st.metrics.clone(),
        )
        .with_context(|| format!("restoring experiment `{id}`"))?;
        st.experiments
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id, exp);
    }
    Ok(())
}

/// Build the state, the services and the server; `bound` is an already bound listener.
pub async fn serve(
    a: LearnerArgs,
    listener: tokio::net::TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<()> {
    std::fs::create_dir_all(&a.data)
        .with_context(|| format!("cannot create {}", a.data.display()))?;
    let metrics = Arc::new(Metrics::new()?);
    if let Some(addr) = a.metrics {
        let l = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("cannot bind metrics address {addr}"))?;
        tokio::spawn(metrics::serve(l, metrics.clone()));
    }
    let st = Arc::new(State {
        data: a.data.clone(),
        opts: Options { wal: !a.no_wal },
        metrics,
        experiments: RwLock::new(HashMap::new()),
        ready: AtomicBool::new(false),
    });
    let (health, health_svc) = tonic_health::server::health_reporter();
    health
        .set_service_status("", tonic_health::ServingStatus::NotServing)
        .await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(concerto_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let svc = || Svc(st.clone());
    let token = a
        .token_file
        .as_deref()
        .map(concerto_client::read_token)
        .transpose()?;
    let auth = RequireToken::new(token);
    let mut builder = tonic::transport::Server::builder().tcp_nodelay(true);
    if let (Some(cert), Some(key)) = (&a.tls_cert, &a.tls_key) {
        let read =
            |p: &PathBuf| std::fs::read(p).with_context(|| format!("cannot read {}", p.display()));
        let identity = tonic::transport::Identity::from_pem(read(cert)?, read(key)?);
        builder = builder
            .tls_config(tonic::transport::ServerTlsConfig::new().identity(identity))
            .context("TLS certificate or key")?;
    }
    let server = builder
        .add_service(health_svc)
        .add_service(reflection)
        .add_service(InterceptedService::new(
            ExperimentServiceServer::new(svc()),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            LearnerServiceServer::new(svc()).max_decoding_message_size(MAX_MESSAGE),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            PolicyServiceServer::new(svc()),
            auth,
        ));
    let (stop_tx, stop_rx) = oneshot::channel::<()>();
    let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener);
    let server_task = tokio::spawn(server.serve_with_incoming_shutdown(incoming, async move {
        let _ = stop_rx.await;
    }));

    // Restore while answering NOT_SERVING.
    let st2 = st.clone();
    tokio::task::spawn_blocking(move || restore_all(&st2)).await??;
    st.ready.store(true, Ordering::Release);
    for name in [
        "",
        "concerto.v1.ExperimentService",
        "concerto.v1.LearnerService",
        "concerto.v1.PolicyService",
    ] {
        health
            .set_service_status(name, tonic_health::ServingStatus::Serving)
            .await;
    }
    tracing::info!(listen = %a.listen, "learner serving");
    eprintln!("learner serving on {}", a.listen);

    // Periodic checkpoints.
    let st3 = st.clone();
    let period = Duration::from_secs_f64(a.checkpoint_secs.max(0.5));
    let ticker = tokio::spawn(async move {
        let mut t = tokio::time::interval(period);
        t.tick().await;
        loop {
            t.tick().await;
            let exps: Vec<_> = st3
                .experiments
                .read()
                .unwrap_or_else(|e| e.into_inner())
                .values()
                .cloned()
                .collect();
            for e in exps {
                let _ = e.tx.try_send(Cmd::Checkpoint(None));
            }
        }
    });

    shutdown.await;
    eprintln!("learner: shutting down, writing checkpoints");
    ticker.abort();
    health
        .set_service_status("", tonic_health::ServingStatus::NotServing)
        .await;
    let _ = stop_tx.send(());
    let exps: Vec<_> = st
        .experiments
        .read()
        .unwrap_or_else(|e| e.into_inner())
        .values()
        .cloned()
        .collect();
    for e in exps {
        let (tx, rx) = oneshot::channel();
        if e.tx.send(Cmd::Shutdown(tx)).await.is_ok() {
            match tokio::time::timeout(Duration::from_secs(120), rx).await {
                Ok(Ok(Ok(()))) => {}
                Ok(Ok(Err(err))) => {
                    tracing::error!(experiment = %e.id, "final checkpoint failed: {err:#}")
                }
                _ => tracing::error!(experiment = %e.id, "final checkpoint did not finish"),
            }
        }
    }
    let _ = tokio::time::timeout(Duration::from_secs(5), server_task).await;
    Ok(())
}

pub async fn terminated() {
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(_) => return std::future::pending().await,
            };
        tokio::select! {
            _ = term.recv() => {},
            _ = tokio::signal::ctrl_c() => {},
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

pub fn run(a: LearnerArgs) -> Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(a.listen)
            .await
            .with_context(|| format!("cannot listen on {}", a.listen))?;
        serve(a, listener, terminated()).await
    })
}
