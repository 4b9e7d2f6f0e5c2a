//! `concerto learner --listen ADDR --data DIR [--metrics ADDR]`: the server setup of the gRPC
//! learner. The experiment, learner and policy services (one file each) over the registry of
//! experiment threads, `grpc.health.v1` (NOT_SERVING while restoring), server reflection (v1 and
//! v1alpha), and the bounds that keep one client from exhausting the learner for the others:
//! message size, a learner-wide decode budget, streams per connection, idle timeout, keep-alive.
//! Checkpoints every `--checkpoint-secs` and on SIGTERM.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use crate::error::{Result, ServerError};
use concerto_experiment::Limits;
use concerto_persist::Fsync;
use concerto_proto::v1::experiment_service_server::ExperimentServiceServer;
use concerto_proto::v1::learner_service_server::LearnerServiceServer;
use concerto_proto::v1::policy_service_server::PolicyServiceServer;
use tokio::sync::oneshot;
use tonic::service::interceptor::InterceptedService;

use super::auth::RequireToken;
use super::core::{Cmd, Options};
use super::experiment_service::Experiments;
use super::learner_service::Learners;
use super::limits::{Budget, BudgetLayer, IdleIo};
use super::metrics::{self, Metrics};
use super::policy_service::Policies;
use super::registry::Registry;
use super::standard;
use crate::ServerOptions;

/// HTTP/2's largest flow-control window (2^31 − 1).
const MAX_WINDOW: u64 = (1 << 31) - 1;

/// (stream, connection) windows in bytes: the connection has room for every stream's.
fn windows(stream_kib: u32, max_streams: u32) -> (u32, u32) {
    let stream = (u64::from(stream_kib.max(1)) << 10).min(MAX_WINDOW);
    let conn = (u64::from(max_streams.max(1)) * stream).min(MAX_WINDOW);
    (stream as u32, conn as u32)
}

/// Largest request message accepted (bytes); a larger one is RESOURCE_EXHAUSTED.
pub const MAX_MESSAGE: usize = 64 << 20;

/// Accept connections, each wrapped in the idle timeout.
fn incoming(
    listener: tokio::net::TcpListener,
    idle: Duration,
) -> impl tokio_stream::Stream<Item = std::io::Result<IdleIo>> {
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    tokio::spawn(async move {
        loop {
            let r = listener.accept().await.map(|(s, _)| {
                let _ = s.set_nodelay(true);
                IdleIo::new(s, idle)
            });
            if let Err(e) = &r {
                // EMFILE and the like: keep serving the connections we have.
                tracing::warn!("accept: {e}");
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
            if tx.send(r).await.is_err() {
                return;
            }
        }
    });
    tokio_stream::wrappers::ReceiverStream::new(rx)
}

/// Build the registry, the services and the server on an already bound listener.
pub async fn serve(
    a: ServerOptions,
    read_warm: crate::ReadWarm,
    listener: tokio::net::TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<()> {
    let data = a.data.clone();
    std::fs::create_dir_all(&data).map_err(ServerError::io("cannot create", &data))?;
    let metrics = Arc::new(Metrics::new()?);
    if let Some(addr) = a.metrics {
        let l = tokio::net::TcpListener::bind(addr)
            .await
            .map_err(|source| ServerError::Bind {
                what: "the metrics address",
                addr,
                source,
            })?;
        tokio::spawn(metrics::serve(l, metrics.clone()));
    }
    let opts = Options {
        wal: !a.no_wal,
        fsync: a.fsync,
        panic_experiment: fault_injection::panic_experiment(),
        lease_ttl: Duration::from_secs(a.lease_secs),
        max_experiments: a.max_experiments,
    };
    metrics
        .bounds
        .with_label_values(&["max_experiments"])
        .set(i64::try_from(a.max_experiments).unwrap_or(i64::MAX));
    let limits = Limits {
        max_replay_bytes: a.max_replay_mib.saturating_mul(1 << 20),
        ..Limits::default()
    };
    let registry = Arc::new(Registry::new(data, opts, limits, metrics, read_warm));
    let budget = Budget::new(a.decode_budget_mib.saturating_mul(1 << 20), MAX_MESSAGE);
    let idle = Duration::from_secs(a.idle_timeout_secs.max(1));
    let health = tonic_health::server::HealthReporter::new();
    health
        .set_service_status("", tonic_health::ServingStatus::NotServing)
        .await;
    let (reflection_v1, reflection_v1alpha) = standard::reflection(&[
        concerto_proto::FILE_DESCRIPTOR_SET,
        tonic_health::pb::FILE_DESCRIPTOR_SET,
    ])?;
    let token = a
        .token_file
        .as_deref()
        .map(concerto_client::read_token)
        .transpose()?;
    let auth = RequireToken::new(token);
    let keepalive = Duration::from_secs(a.keepalive_secs.max(1));
    let (stream_window, connection_window) =
        windows(a.stream_window_kib, a.max_streams_per_connection);
    let mut builder = tonic::transport::Server::builder()
        .tcp_nodelay(true)
        .max_concurrent_streams(a.max_streams_per_connection.max(1))
        // Data buffered for a stream whose message waits for the decode budget holds the
        // connection's window; the connection window is every stream's window, so streams that
        // wait never stall the one being received.
        .initial_stream_window_size(stream_window)
        .initial_connection_window_size(connection_window)
        .http2_keepalive_interval(Some(keepalive))
        .http2_keepalive_timeout(Some(keepalive));
    if let (Some(cert), Some(key)) = (&a.tls_cert, &a.tls_key) {
        let read = |p: &PathBuf| std::fs::read(p).map_err(ServerError::io("cannot read", p));
        let identity = tonic::transport::Identity::from_pem(read(cert)?, read(key)?);
        builder =
            builder.tls_config(tonic::transport::ServerTlsConfig::new().identity(identity))?;
    }
    let learners = Learners {
        registry: registry.clone(),
        budget: budget.clone(),
        stream_idle: idle,
    };
    let server = builder
        .layer(BudgetLayer(budget))
        .add_service(standard::health(health.clone()))
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(InterceptedService::new(
            ExperimentServiceServer::new(Experiments(registry.clone()))
                .max_decoding_message_size(MAX_MESSAGE),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            LearnerServiceServer::new(learners).max_decoding_message_size(MAX_MESSAGE),
            auth.clone(),
        ))
        .add_service(InterceptedService::new(
            PolicyServiceServer::new(Policies(registry.clone()))
                .max_decoding_message_size(MAX_MESSAGE),
            auth,
        ));
    let (stop_tx, stop_rx) = oneshot::channel::<()>();
    let server_task = tokio::spawn(server.serve_with_incoming_shutdown(
        incoming(listener, idle),
        async move {
            let _ = stop_rx.await;
        },
    ));

    // Restore each experiment; each answers as soon as its own restore is done (until then
    // UNAVAILABLE), and health says SERVING once all are.
    let r2 = registry.clone();
    let work = tokio::task::spawn_blocking(move || r2.list_for_restore()).await??;
    registry.set_ready();
    let r2 = registry.clone();
    tokio::task::spawn_blocking(move || r2.restore_each(work)).await?;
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

    // Periodic checkpoints: a due flag per experiment (never lost), and a wake-up if the channel
    // has room (a busy thread sees the flag after its current batch).
    let r3 = registry.clone();
    let period = Duration::from_secs_f64(a.checkpoint_secs.max(0.5));
    let ticker = tokio::spawn(async move {
        let mut t = tokio::time::interval(period);
        t.tick().await;
        loop {
            t.tick().await;
            for e in r3.running() {
                e.checkpoint_due
                    .store(true, std::sync::atomic::Ordering::Release);
                let _ = e.tx.try_send(Cmd::Checkpoint);
            }
        }
    });

    // Once an fsync interval: `--fsync interval` forces every experiment's log to the disk, and
    // statuses left partly refreshed by a burst of batches are refreshed whole.
    let r4 = registry.clone();
    let syncer = tokio::spawn(async move {
        let mut t = tokio::time::interval(Fsync::INTERVAL);
        loop {
            t.tick().await;
            for e in r4.running() {
                let _ = e.tx.try_send(Cmd::Tick);
            }
        }
    });

    shutdown.await;
    eprintln!("learner: shutting down, writing checkpoints");
    ticker.abort();
    syncer.abort();
    health
        .set_service_status("", tonic_health::ServingStatus::NotServing)
        .await;
    let _ = stop_tx.send(());
    for e in registry.running() {
        let (tx, rx) = oneshot::channel();
        if e.tx.send(Cmd::Shutdown(tx)).await.is_ok() {
            match tokio::time::timeout(Duration::from_secs(120), rx).await {
                Ok(Ok(Ok(()))) => {}
                Ok(Ok(Err(err))) => {
                    tracing::error!(experiment = %e.id, "final checkpoint failed: {err}")
                }
                _ => tracing::error!(experiment = %e.id, "final checkpoint did not finish"),
            }
        }
    }
    let _ = tokio::time::timeout(Duration::from_secs(5), server_task).await;
    Ok(())
}

/// The tests' fault injection, compiled in only with `--features fault-injection` (tests/run.sh
/// builds the binary it tests that way); a release built without it reads no such variable.
mod fault_injection {
    /// `CONCERTO_FAULT_PANIC_EXPERIMENT=ID`: that experiment's thread panics on its first batch.
    #[cfg(feature = "fault-injection")]
    pub fn panic_experiment() -> Option<String> {
        std::env::var("CONCERTO_FAULT_PANIC_EXPERIMENT").ok()
    }

    #[cfg(not(feature = "fault-injection"))]
    pub fn panic_experiment() -> Option<String> {
        None
    }
}
