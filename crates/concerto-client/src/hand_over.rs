//! [`HandOver`]: the control loop's side of the upload channel. With [`Surplus::DropOldest`] it
//! never waits: if the channel itself is full (the uploader has not run for a while: it drains
//! eagerly otherwise, and drops from its own buffer), the batch is dropped here and counted. With
//! [`Surplus::Wait`] it blocks until the uploader takes the batch (backpressure).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use concerto_policy::Batch;
use tokio::sync::mpsc;

use crate::Surplus;

/// Batches and transitions a [`HandOver`] dropped because the channel was full.
#[derive(Debug, Default)]
pub struct HandOverDrops {
    pub batches: AtomicU64,
    pub transitions: AtomicU64,
}

pub struct HandOver {
    tx: mpsc::Sender<Batch>,
    surplus: Surplus,
    drops: Arc<HandOverDrops>,
}

impl HandOver {
    pub fn new(tx: mpsc::Sender<Batch>, surplus: Surplus) -> Self {
        HandOver {
            tx,
            surplus,
            drops: Arc::default(),
        }
    }

    /// The drop counters (read by whoever reports the host's status).
    pub fn drops(&self) -> Arc<HandOverDrops> {
        self.drops.clone()
    }

    /// Hand `b` to the uploader; `false` once the uploader has gone (the host should stop).
    /// Must not be called from inside an async runtime with [`Surplus::Wait`] (it blocks).
    pub fn push(&self, b: Batch) -> bool {
        match self.surplus {
            Surplus::Wait => self.tx.blocking_send(b).is_ok(),
            Surplus::DropOldest => match self.tx.try_send(b) {
                Ok(()) => true,
                Err(mpsc::error::TrySendError::Full(b)) => {
                    self.drops.batches.fetch_add(1, Ordering::Relaxed);
                    self.drops
                        .transitions
                        .fetch_add(b.transitions.len() as u64, Ordering::Relaxed);
                    true
                }
                Err(mpsc::error::TrySendError::Closed(_)) => false,
            },
        }
    }

    /// Hand over the last batch of a stopping host, waiting for room (the loop is over).
    pub fn push_last(&self, b: Batch) {
        let _ = self.tx.blocking_send(b);
    }
}
