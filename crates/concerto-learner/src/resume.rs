//! What a service needs around the learner to be restartable and idempotent: flat batches (concerto-policy's
//! [`FlatBatch`]: ingest without one allocation per transition), the per-worker ledger that makes a resent batch count
//! once, and checkpoints of the whole learning state. All plain values: no I/O here.
//!
//! A checkpoint is split so that it never copies the replay ring: [`Learner::checkpoint`] returns
//! the small part (counters, SAC state bytes, and where the ring stands as a [`ReplayMark`]), and the
//! caller reads the ring's rows in place through [`Learner::replay`] and
//! [`ReplayBuffer::rows_since`], writing only the rows pushed since its previous checkpoint.
//! [`Learner::restore`] takes the small part back and lets the caller feed the rows into the ring
//! (each into the slot it had) through a [`ReplayRestore`].

use std::collections::BTreeMap;

use concerto_composer::{Composer, RewardWindow};
use concerto_policy::FlatBatch;
use concerto_sac::{ObsLayout, ReplayBuffer, ReplayMark, ReplayRestore, SacConfig};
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
    /// Update credit forgiven by the realtime pace (absent in checkpoints of older learners).
    #[serde(default)]
    pub forgone_credit: f64,
}

/// Everything needed to continue a learner where it stopped, except the replay rows themselves
/// (those stay in the ring and are read in place: [`Learner::replay`]). Small: no allocation
/// proportional to the replay.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerCheckpoint {
    pub counters: LearnerCounters,
    /// [`concerto_sac::Sac::state_bytes`]: actor, critics, targets, optimiser states, α, counters
    /// (the random streams are derived from those counters, so this is the RNG state too).
    pub sac_state: Vec<u8>,
    /// Where the replay ring stands (capacity, rows ever pushed, length, write head, shapes); with
    /// the live rows it rebuilds the ring slot for slot.
    pub replay: ReplayMark,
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
        self.bound_backlog();
        Ok(b.count)
    }

    /// Observation length of the transitions this learner takes.
    pub fn obs_dim(&self) -> usize {
        self.sac.actor_spec().layout.obs_dim()
    }

    /// The learner's state as a value, replay rows excepted: the ring is only marked
    /// ([`LearnerCheckpoint::replay`]); its rows are read in place with
    /// [`ReplayBuffer::rows_since`] on [`Learner::replay`]. Cost: the SAC state bytes (networks
    /// and optimiser moments), independent of the replay size.
    pub fn checkpoint(&self) -> LearnerCheckpoint {
        LearnerCheckpoint {
            counters: LearnerCounters {
                version: self.version,
                updates_at_publish: self.updates_at_publish,
                accepted: self.accepted,
                pending_initial: self.pending_initial,
                composer: self.composer.clone(),
                forgone_credit: self.forgone_credit,
            },
            sac_state: self.sac.state_bytes(),
            replay: self.sac.replay().mark(),
        }
    }

    /// The replay ring (read only), for writing its rows since a mark.
    pub fn replay(&self) -> &ReplayBuffer {
        self.sac.replay()
    }

    /// A learner built with the same configuration as the one checkpointed, in its checkpointed
    /// state. `fill` gets the ring, emptied and expecting the rows
    /// `ck.replay.oldest() .. ck.replay.total` in order ([`ReplayRestore::put_row`]); it returns
    /// the caller's own error type (e.g. one naming the file a row came from), and the rows count
    /// only if it returns `Ok` having put all of them.
    pub fn restore<E, F>(
        cfg: LearnerConfig,
        sac_cfg: &SacConfig,
        layout: ObsLayout,
        ck: &LearnerCheckpoint,
        fill: F,
    ) -> Result<Self, E>
    where
        E: From<LearnerError>,
        F: FnOnce(&mut ReplayRestore<'_>) -> Result<(), E>,
    {
        let mut l = Learner::new(cfg, sac_cfg, layout)?;
        l.sac
            .load_state_bytes(&ck.sac_state)
            .map_err(LearnerError::from)?;
        let c = &ck.counters;
        if l.composer.is_some() != c.composer.is_some() {
            return Err(LearnerError::BadTransition {
                index: 0,
                reason: "checkpoint composer setting differs from the configuration".into(),
            }
            .into());
        }
        let mut r = l
            .sac
            .restore_replay(&ck.replay)
            .map_err(LearnerError::from)?;
        fill(&mut r)?;
        r.finish().map_err(LearnerError::from)?;
        l.composer = c.composer.clone();
        l.version = c.version;
        l.updates_at_publish = c.updates_at_publish;
        l.accepted = c.accepted;
        l.pending_initial = c.pending_initial;
        l.forgone_credit = c.forgone_credit;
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
