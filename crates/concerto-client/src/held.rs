//! The batches an upload holds until the learner acknowledges them, in sequence order, with the
//! counts the surplus policy and the status need: how many transitions they carry, and which of
//! them were ever put on a stream (those may already be stored by the learner, so they are never
//! the ones dropped).

use std::collections::VecDeque;

use concerto_proto::v1;

#[derive(Debug, Default)]
pub(crate) struct Held {
    q: VecDeque<v1::TransitionBatch>,
    transitions: u64,
    /// The highest sequence ever sent on any stream.
    sent_through: u64,
}

impl Held {
    pub fn len(&self) -> usize {
        self.q.len()
    }

    pub fn is_empty(&self) -> bool {
        self.q.is_empty()
    }

    /// Transitions of the held batches.
    pub fn transitions(&self) -> u64 {
        self.transitions
    }

    pub fn front(&self) -> Option<&v1::TransitionBatch> {
        self.q.front()
    }

    pub fn back(&self) -> Option<&v1::TransitionBatch> {
        self.q.back()
    }

    pub fn get(&self, i: usize) -> Option<&v1::TransitionBatch> {
        self.q.get(i)
    }

    pub fn iter(&self) -> impl Iterator<Item = &v1::TransitionBatch> {
        self.q.iter()
    }

    /// Give every held batch the lease of a new registration.
    pub fn set_lease(&mut self, lease: u64) {
        for b in &mut self.q {
            b.lease = lease;
        }
    }

    pub fn push(&mut self, m: v1::TransitionBatch) {
        self.transitions += u64::from(m.count);
        self.q.push_back(m);
    }

    pub fn pop_front(&mut self) -> Option<v1::TransitionBatch> {
        let m = self.q.pop_front()?;
        self.transitions -= u64::from(m.count);
        Some(m)
    }

    /// Forget everything; returns the transitions forgotten.
    pub fn clear(&mut self) -> u64 {
        self.q.clear();
        std::mem::take(&mut self.transitions)
    }

    /// Batch `sequence` is going out on a stream.
    pub fn mark_sent(&mut self, sequence: u64) {
        self.sent_through = self.sent_through.max(sequence);
    }

    /// Drop the oldest batch never sent on any stream; returns its transition count (`None` if
    /// every held batch was sent).
    pub fn drop_oldest_unsent(&mut self) -> Option<u64> {
        let i = self.q.iter().position(|b| b.sequence > self.sent_through)?;
        let m = self.q.remove(i)?;
        self.transitions -= u64::from(m.count);
        Some(u64::from(m.count))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(sequence: u64, count: u32) -> v1::TransitionBatch {
        v1::TransitionBatch {
            sequence,
            count,
            ..Default::default()
        }
    }

    #[test]
    fn drops_the_oldest_batch_never_sent_and_counts_transitions() {
        let mut h = Held::default();
        for s in 1..=4 {
            h.push(batch(s, 10 * s as u32));
        }
        assert_eq!(h.transitions(), 100);
        h.mark_sent(2);
        assert_eq!(h.drop_oldest_unsent(), Some(30), "3 is the oldest unsent");
        assert_eq!(h.drop_oldest_unsent(), Some(40));
        assert_eq!(h.drop_oldest_unsent(), None, "1 and 2 were sent");
        assert_eq!(h.transitions(), 30);
        assert_eq!(h.pop_front().map(|b| b.sequence), Some(1));
        assert_eq!(h.clear(), 20);
        assert!(h.is_empty());
    }
}
