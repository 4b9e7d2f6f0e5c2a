//! The side effects of an experiment's step on the learner: the write-ahead log before a batch
//! is stored, the policy store and the version watch on publication.

use crate::error::Result;
use concerto_experiment::{BatchIn, Effects};
use concerto_learner::Publication;
use concerto_proto::v1;
use concerto_store::PolicyStore;
use prost::Message;
use tokio::sync::watch;

use concerto_persist::wal::Wal;

use crate::metrics::ExperimentMetrics;

/// The service's side of a step: the write-ahead log before storing, the policy store and the
/// version watch on publication.
pub(super) struct ServiceEffects<'a> {
    pub(super) batch: &'a v1::TransitionBatch,
    pub(super) wal: Option<(&'a mut Wal, &'a mut Vec<u8>)>,
    pub(super) store: &'a PolicyStore,
    pub(super) version_tx: &'a watch::Sender<u64>,
    pub(super) metrics: &'a ExperimentMetrics,
    pub(super) id: &'a str,
}

impl Effects for ServiceEffects<'_> {
    fn persist(&mut self, _b: &BatchIn<'_>) -> Result<(), String> {
        let Some((wal, buf)) = self.wal.as_mut() else {
            return Ok(());
        };
        // One reused buffer: a fresh ~300 B-per-transition Vec per batch costs page faults.
        buf.clear();
        self.batch
            .encode(*buf)
            .map_err(|e| format!("encoding the batch for the write-ahead log: {e}"))?;
        wal.append(buf)
            .map_err(|e| format!("write-ahead log: {e}; resend"))
    }

    fn publish(&mut self, p: &Publication) -> Result<(), String> {
        publish(self.store, self.version_tx, self.metrics, self.id, p).map_err(|e| format!("{e}"))
    }
}

/// The side effects of work without a batch (the publish loop after restore or after the
/// realtime pace's updates): the policy store and the version watch.
pub(super) struct PublishFx<'a> {
    pub(super) store: &'a PolicyStore,
    pub(super) version_tx: &'a watch::Sender<u64>,
    pub(super) metrics: &'a ExperimentMetrics,
    pub(super) id: &'a str,
}

impl Effects for PublishFx<'_> {
    fn publish(&mut self, p: &Publication) -> Result<(), String> {
        publish(self.store, self.version_tx, self.metrics, self.id, p).map_err(|e| format!("{e}"))
    }
}

pub(super) fn publish(
    store: &PolicyStore,
    version_tx: &watch::Sender<u64>,
    metrics: &ExperimentMetrics,
    id: &str,
    p: &Publication,
) -> Result<()> {
    let latest = store.latest()?.unwrap_or(0);
    if p.lineage.version > latest {
        store.put(p.lineage.version, &p.lineage, &p.weights)?;
        tracing::info!(experiment = %id, version = p.lineage.version, branch = %p.lineage.branch, "published");
    }
    metrics.policy_version.set(p.lineage.version as i64);
    version_tx.send_replace(p.lineage.version);
    Ok(())
}
