//! Prometheus metrics of the learner and a minimal text endpoint (`GET` anything → the exposition).

use std::sync::Arc;

use anyhow::Result;
use prometheus::{Encoder, GaugeVec, IntCounter, IntGauge, Opts, Registry, TextEncoder};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

pub struct Metrics {
    pub registry: Registry,
    pub transitions_accepted: IntCounter,
    pub batches_rejected: IntCounter,
    pub sac_updates: IntCounter,
    pub policy_version: IntGauge,
    pub replay_size: IntGauge,
    pub avg_reward: GaugeVec,
}

impl Metrics {
    pub fn new() -> Result<Self> {
        let registry = Registry::new();
        let transitions_accepted = IntCounter::new(
            "concerto_transitions_accepted_total",
            "Transitions accepted into replay (resends counted once).",
        )?;
        let batches_rejected = IntCounter::new(
            "concerto_batches_rejected_total",
            "Transition batches rejected as malformed (nothing of them stored).",
        )?;
        let sac_updates =
            IntCounter::new("concerto_sac_updates_total", "SAC gradient updates done.")?;
        let policy_version = IntGauge::new(
            "concerto_policy_version",
            "Latest published policy version.",
        )?;
        let replay_size = IntGauge::new(
            "concerto_replay_size",
            "Transitions held in the replay buffer.",
        )?;
        let avg_reward = GaugeVec::new(
            Opts::new(
                "concerto_avg_reward",
                "Running average cost (eq 99, lower is better) a worker reported with its latest batch.",
            ),
            &["experiment", "worker"],
        )?;
        registry.register(Box::new(transitions_accepted.clone()))?;
        registry.register(Box::new(batches_rejected.clone()))?;
        registry.register(Box::new(sac_updates.clone()))?;
        registry.register(Box::new(policy_version.clone()))?;
        registry.register(Box::new(replay_size.clone()))?;
        registry.register(Box::new(avg_reward.clone()))?;
        Ok(Metrics {
            registry,
            transitions_accepted,
            batches_rejected,
            sac_updates,
            policy_version,
            replay_size,
            avg_reward,
        })
    }

    pub fn render(&self) -> Vec<u8> {
        let mut out = Vec::new();
        let _ = TextEncoder::new().encode(&self.registry.gather(), &mut out);
        out
    }
}

/// Serve `GET /metrics` (any path) in Prometheus text format on `listener`.
pub async fn serve(listener: tokio::net::TcpListener, metrics: Arc<Metrics>) {
    loop {
        let Ok((mut sock, _)) = listener.accept().await else {
            continue;
        };
        let m = metrics.clone();
        tokio::spawn(async move {
            let mut buf = [0u8; 2048];
            let read =
                tokio::time::timeout(std::time::Duration::from_secs(5), sock.read(&mut buf)).await;
            if !matches!(read, Ok(Ok(n)) if n > 0) {
                return;
            }
            let body = m.render();
            let head = format!(
                "HTTP/1.1 200 OK\r\nContent-Type: text/plain; version=0.0.4\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                body.len()
            );
            let _ = tokio::time::timeout(std::time::Duration::from_secs(5), async {
                sock.write_all(head.as_bytes()).await?;
                sock.write_all(&body).await?;
                sock.shutdown().await
            })
            .await;
        });
    }
}
