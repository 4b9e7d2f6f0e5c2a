//! The local policy, kept at the learner's latest version without the control loop ever
//! waiting on the network: the watcher downloads, the loop swaps between slots.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use concerto_policy::{ActorSpec, Policy};

use crate::LearnerClient;

/// Shared between the control loop and [`watch_policies`].
#[derive(Default)]
pub struct PolicySlot {
    latest: AtomicU64,
    policy: Mutex<Option<(Policy, u64)>>,
}

impl PolicySlot {
    /// Newest version put here so far (0: none).
    pub fn latest(&self) -> u64 {
        self.latest.load(Ordering::Acquire)
    }

    /// Offer a policy (the watcher, or the host's first download).
    pub fn put(&self, policy: Policy, version: u64) {
        *self.policy.lock().unwrap_or_else(|e| e.into_inner()) = Some((policy, version));
        self.latest.store(version, Ordering::Release);
    }

    /// For the control loop, between slots: the waiting policy if it is newer than `have`
    /// (one atomic load when there is none).
    pub fn take_newer(&self, have: u64) -> Option<(Policy, u64)> {
        if self.latest() <= have {
            return None;
        }
        self.policy.lock().unwrap_or_else(|e| e.into_inner()).take()
    }
}

/// Poll the latest version every `period` (or when `wake` is notified, e.g. by an
/// acknowledgement that announces a newer version) and download what is new, until `stop`.
/// A policy that does not fit `spec` is logged and skipped.
pub async fn watch_policies(
    client: LearnerClient,
    experiment: String,
    spec: ActorSpec,
    slot: std::sync::Arc<PolicySlot>,
    wake: std::sync::Arc<tokio::sync::Notify>,
    period: Duration,
    stop: std::sync::Arc<AtomicBool>,
) {
    let mut have = slot.latest();
    while !stop.load(Ordering::Relaxed) {
        if let Ok(v) = client.latest_version(&experiment).await
            && v > have
        {
            match client.fetch_policy(&experiment, v, &spec).await {
                Ok((v, p)) => {
                    have = v;
                    slot.put(p, v);
                    tracing::debug!(version = v, "policy fetched");
                    continue;
                }
                // Wait a period before trying again.
                Err(e) => tracing::warn!("policy {v}: {e}"),
            }
        }
        tokio::select! {
            _ = tokio::time::sleep(period) => {},
            _ = wake.notified() => {},
        }
    }
}
