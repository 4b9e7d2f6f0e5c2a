//! What a service needs around the learner to be restartable and idempotent: ingest of flat
//! batches (concerto-policy's [`FlatBatch`]: no allocation per transition), the per-worker ledger
//! that makes a resent batch count once, and checkpoints of the whole learning state. All plain
//! values: no I/O here.

use std::collections::BTreeMap;

use concerto_composer::{Composer, RewardWindow};
use concerto_policy::FlatBatch;
use concerto_sac::{Device, ObsLayout, ReplayExport, SacConfig};
use serde::{Deserialize, Serialize};

use crate::{Learner, LearnerConfig, LearnerError};

/// Per-worker delivery bookkeeping: the highest acknowledged sequence and what it brought.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WorkerEntry {
    pub last_sequence: u64,
    pub accepted: u64,
}

/// Whether a batch is new or a resend of an acknowledged one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    New,
    Duplicate,
}

/// (worker id, sequence) → counted once. Sequences of a worker must grow; a gap (batches the worker
/// dropped) is allowed, an old sequence is a duplicate.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Ledger {
    pub workers: BTreeMap<u32, WorkerEntry>,
}

impl Ledger {
    pub fn admit(&self, worker: u32, sequence: u64) -> Admission {
        match self.workers.get(&worker) {
            Some(e) if sequence <= e.last_sequence => Admission::Duplicate,
            _ => Admission::New,
        }
    }

    /// Record an accepted batch (call after it is in replay).
    pub fn record(&mut self, worker: u32, sequence: u64, accepted: usize) {
        let e = self.workers.entry(worker).or_default();
        e.last_sequence = e.last_sequence.max(sequence);
        e.accepted += accepted as u64;
    }

    pub fn entry(&self, worker: u32) -> WorkerEntry {
        self.workers.get(&worker).cloned().unwrap_or_default()
    }
}

/// The small part of a checkpoint (counters and composer state); serde-encodable.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LearnerCounters {
    pub version: u64,
    pub updates_at_publish: u64,
    pub accepted: u64,
    pub pending_initial: bool,
    pub composer: Option<(Composer, RewardWindow)>,
}

/// Everything needed to continue a learner where it stopped.
#[derive(Debug, Clone)]
pub struct LearnerCheckpoint {
    pub counters: LearnerCounters,
    /// [`concerto_sac::Sac::state_bytes`]: actor, critics, targets, optimiser states, α, counters.
    pub sac_state: Vec<u8>,
    pub replay: ReplayExport,
}

impl Learner {
    /// [`Learner::ingest`] for a flat batch: validated whole, then stored; nothing is stored on error.
    pub fn ingest_flat(&mut self, b: &FlatBatch<'_>) -> Result<usize, LearnerError> {
        let obs_dim = self.sac.actor_spec().layout.obs_dim();
        let act_dim = 4;
        b.validate(obs_dim, act_dim)?;
        for i in 0..b.count {
            let r = b.reward[i];
            self.sac.push(
                &b.obs[i * obs_dim..(i + 1) * obs_dim],
                &b.action[i * act_dim..(i + 1) * act_dim],
                r,
                &b.next_obs[i * obs_dim..(i + 1) * obs_dim],
                b.done[i],
            )?;
            if let Some((_, w)) = self.composer.as_mut() {
                w.push(-f64::from(r));
            }
        }
        self.accepted += b.count as u64;
        Ok(b.count)
    }

    /// Observation length of the transitions this learner takes.
    pub fn obs_dim(&self) -> usize {
        self.sac.actor_spec().layout.obs_dim()
    }

    /// The learner's whole state as a value (replay included).
    pub fn checkpoint(&self) -> LearnerCheckpoint {
        LearnerCheckpoint {
            counters: LearnerCounters {
                version: self.version,
                updates_at_publish: self.updates_at_publish,
                accepted: self.accepted,
                pending_initial: self.pending_initial,
                composer: self.composer.clone(),
            },
            sac_state: self.sac.state_bytes(),
            replay: self.sac.export_replay(),
        }
    }

    /// A learner built with the same configuration as the one checkpointed, in its checkpointed state.
    pub fn restore(
        cfg: LearnerConfig,
        sac_cfg: &SacConfig,
        layout: ObsLayout,
        device: &Device,
        ck: &LearnerCheckpoint,
    ) -> Result<Self, LearnerError> {
        let mut l = Learner::new(cfg, sac_cfg, layout, device)?;
        l.sac.load_state_bytes(&ck.sac_state)?;
        l.sac.import_replay(&ck.replay)?;
        let c = &ck.counters;
        if l.composer.is_some() != c.composer.is_some() {
            return Err(LearnerError::BadTransition {
                index: 0,
                reason: "checkpoint composer setting differs from the configuration".into(),
            });
        }
        l.composer = c.composer.clone();
        l.version = c.version;
        l.updates_at_publish = c.updates_at_publish;
        l.accepted = c.accepted;
        l.pending_initial = c.pending_initial;
        Ok(l)
    }

    /// Never number a new version at or below `floor` (versions published after the checkpoint a
    /// learner was restored from already exist in the store).
    pub fn raise_version_floor(&mut self, floor: u64) {
        if floor > self.version {
            self.version = floor;
            self.pending_initial = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ledger_counts_a_resend_once() {
        let mut l = Ledger::default();
        assert_eq!(l.admit(1, 1), Admission::New);
        l.record(1, 1, 10);
        assert_eq!(l.admit(1, 1), Admission::Duplicate);
        assert_eq!(l.admit(1, 3), Admission::New);
        l.record(1, 3, 5);
        assert_eq!(l.admit(1, 2), Admission::Duplicate);
        assert_eq!(
            l.entry(1),
            WorkerEntry {
                last_sequence: 3,
                accepted: 15
            }
        );
        assert_eq!(l.entry(2), WorkerEntry::default());
    }
}
