//! `concerto bench ingest`: transitions per second a learner accepts from 4 local workers over
//! loopback gRPC — replay inserts, ledger and write-ahead log, no SAC updates (learning never starts).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use concerto_proto::v1;
use concerto_proto::v1::experiment_service_client::ExperimentServiceClient;
use concerto_proto::v1::learner_service_client::LearnerServiceClient;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Endpoint;

use concerto_server::{ServerOptions, serve};

#[derive(Args, Debug)]
pub struct IngestBench {
    /// Seconds to measure for (after a 1 s warm-up).
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Local workers (each its own connection and stream).
    #[arg(long, default_value_t = 4)]
    pub workers: u32,
    /// Transitions per batch.
    #[arg(long, default_value_t = 1024)]
    pub batch: usize,
    /// Distinct worker ids the batches carry, spread over the local workers' streams (each
    /// stream cycles through its share); default: one per local worker.
    #[arg(long)]
    pub worker_ids: Option<u32>,
    /// Also measure without the write-ahead log.
    #[arg(long)]
    pub no_wal: bool,
    /// The learner's `--fsync` mode for the write-ahead log.
    #[arg(long, default_value_t = concerto_persist::Fsync::Interval)]
    pub fsync: concerto_persist::Fsync,
    /// Parent of the learner's data directory (a fresh one inside it, removed afterwards);
    /// default: the OS's temporary directory. Put it on the disk whose fsync you measure.
    #[arg(long)]
    pub data_parent: Option<std::path::PathBuf>,
    /// The learner's `--stream-window-kib`.
    #[arg(long, default_value_t = 64)]
    pub stream_window_kib: u32,
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: IngestBench) -> Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(bench(a))
}

async fn bench(a: IngestBench) -> Result<()> {
    let data = a
        .data_parent
        .clone()
        .unwrap_or_else(std::env::temp_dir)
        .join(format!("concerto-ingest-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&data);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let largs = ServerOptions {
        listen: addr,
        checkpoint_secs: 1e9,
        no_wal: a.no_wal,
        fsync: a.fsync,
        stream_window_kib: a.stream_window_kib,
        ..crate::learner::LearnerArgs::with_data(&data)?.options()?
    };
    let server = tokio::spawn(serve(largs, crate::warm::reader(), listener, async move {
        let _ = stop_rx.await;
    }));
    let url = format!("http://{addr}");
    let ep = Endpoint::from_shared(url)?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true);
    let ch = loop {
        if let Ok(c) = ep.connect().await {
            break c;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let spec = v1::ExperimentSpec {
        condition: "40hz-standard".into(),
        controller: "pid".into(),
        preset: "default".into(),
        config_toml: "[sac]\nlearning_starts = 1000000000000\n".into(),
        seed: 0,
        ..Default::default()
    };
    let id = loop {
        let r = ExperimentServiceClient::new(ch.clone())
            .create_experiment(v1::CreateExperimentRequest {
                spec: Some(spec.clone()),
                experiment_id: "ingest-bench".into(),
            })
            .await;
        match r {
            Ok(r) => break r.into_inner().experiment_id,
            Err(s) if s.code() == tonic::Code::Unavailable => {
                tokio::time::sleep(Duration::from_millis(50)).await
            }
            Err(s) => anyhow::bail!("create experiment: {}", s.message()),
        }
    };
    let reg = LearnerServiceClient::new(ch.clone())
        .register(v1::RegisterRequest {
            experiment_id: id.clone(),
            worker_id: 0,
            ..Default::default()
        })
        .await?
        .into_inner();
    let od = reg.obs_dim as usize;
    let n = a.batch;
    let accepted = Arc::new(AtomicU64::new(0));
    let batches = Arc::new(AtomicU64::new(0));
    let ids_per_stream = (a.worker_ids.unwrap_or(a.workers) / a.workers.max(1)).max(1);
    let streams = a.workers;
    let mut tasks = Vec::new();
    let deadline = Instant::now() + Duration::from_secs_f64(1.0 + a.seconds);
    for w in 0..a.workers {
        let ch = ep.connect().await.context("connect")?;
        let accepted = accepted.clone();
        let batches = batches.clone();
        let id = id.clone();
        tasks.push(tokio::spawn(async move {
            let template = v1::TransitionBatch {
                experiment_id: id,
                worker_id: w,
                sequence: 0,
                policy_version: 1,
                count: n as u32,
                obs: (0..n * od).map(|i| (i % 97) as f32 * 0.01).collect(),
                action: vec![0.1; n * 4],
                reward: vec![-0.2; n],
                next_obs: (0..n * od).map(|i| (i % 89) as f32 * 0.01).collect(),
                done: vec![false; n],
                avg_reward: Some(0.2),
                env_steps: 0,
                progress: None,
                lease: 0,
            };
            let (tx, rx) = tokio::sync::mpsc::channel(8);
            let mut client = LearnerServiceClient::new(ch).max_encoding_message_size(64 << 20);
            let feeder = tokio::spawn(async move {
                // Round r sends sequence r + 1 for each of this stream's worker ids.
                let mut seq = 1;
                'rounds: while Instant::now() < deadline {
                    for k in 0..ids_per_stream {
                        let mut b = template.clone();
                        b.worker_id = w + k * streams;
                        b.sequence = seq;
                        b.env_steps = seq * n as u64 * 2;
                        if tx.send(b).await.is_err() {
                            break 'rounds;
                        }
                    }
                    seq += 1;
                }
            });
            let mut acks = client
                .push_stream(ReceiverStream::new(rx))
                .await?
                .into_inner();
            while let Some(ack) = acks.message().await? {
                accepted.fetch_add(u64::from(ack.accepted), Ordering::Relaxed);
                batches.fetch_add(1, Ordering::Relaxed);
            }
            let _ = feeder.await;
            Ok::<(), anyhow::Error>(())
        }));
    }
    tokio::time::sleep(Duration::from_secs(1)).await;
    let (t0, a0, b0) = (
        Instant::now(),
        accepted.load(Ordering::Relaxed),
        batches.load(Ordering::Relaxed),
    );
    tokio::time::sleep(Duration::from_secs_f64(a.seconds)).await;
    let (dt, a1, b1) = (
        t0.elapsed().as_secs_f64(),
        accepted.load(Ordering::Relaxed),
        batches.load(Ordering::Relaxed),
    );
    let tps = (a1 - a0) as f64 / dt;
    let bps = (b1 - b0) as f64 / dt;
    let ids = ids_per_stream * streams;
    for t in tasks {
        let _ = t.await;
    }
    let _ = stop_tx.send(());
    let _ = server.await;
    let _ = std::fs::remove_dir_all(&data);
    if a.json {
        let fsync = a.fsync.to_string();
        println!(
            "{}",
            serde_json::json!({ "transitions_per_second": tps, "batches_per_second": bps, "worker_ids": ids, "wal": !a.no_wal, "fsync": fsync })
        );
    } else {
        println!(
            "ingest: {tps:.0} transitions/s, {bps:.0} batches/s from {} workers over loopback gRPC ({ids} worker ids, batch {n}, {od} obs floats, write-ahead log {})",
            a.workers,
            if a.no_wal {
                "off".to_string()
            } else {
                format!("on, --fsync {}", a.fsync)
            }
        );
    }
    Ok(())
}
