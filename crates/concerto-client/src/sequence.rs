//! Batch sequence numbers of one worker id: from the learner's last acknowledged one on,
//! strictly increasing, at most `u64::MAX`, never wrapping (a wrapped number would be below the
//! learner's ledger entry, and a resent batch at or below it counts as a duplicate: data lost
//! silently). Exhaustion is [`ClientError::SequenceExhausted`], a permanent error.

use crate::ClientError;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sequencer {
    worker_id: u32,
    /// The number the next batch gets; `None`: `u64::MAX` has been used.
    next: Option<u64>,
}

impl Sequencer {
    /// Numbering after `last_acked` (0 = nothing acknowledged yet: the first batch is 1).
    pub fn after(worker_id: u32, last_acked: u64) -> Self {
        Self {
            worker_id,
            next: last_acked.checked_add(1),
        }
    }

    /// The next batch's number.
    pub fn next(&mut self) -> Result<u64, ClientError> {
        let n = self.next.ok_or(ClientError::SequenceExhausted {
            worker_id: self.worker_id,
        })?;
        self.next = n.checked_add(1);
        Ok(n)
    }

    /// The learner (re-registered) has acknowledged up to `last_acked`: never number at or below it.
    pub fn skip_past(&mut self, last_acked: u64) {
        if let Some(n) = self.next {
            self.next = Some(n.max(last_acked.saturating_add(1)));
            if last_acked == u64::MAX {
                self.next = None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_from_the_last_acknowledged_on() {
        let mut s = Sequencer::after(1, 0);
        assert_eq!(s.next().unwrap(), 1);
        assert_eq!(s.next().unwrap(), 2);
        s.skip_past(10);
        assert_eq!(s.next().unwrap(), 11);
        s.skip_past(5);
        assert_eq!(s.next().unwrap(), 12, "never goes back");
    }

    #[test]
    fn exhaustion_is_an_error_not_a_wrap() {
        let mut s = Sequencer::after(7, u64::MAX - 2);
        assert_eq!(s.next().unwrap(), u64::MAX - 1);
        assert_eq!(s.next().unwrap(), u64::MAX);
        for _ in 0..2 {
            assert!(matches!(
                s.next(),
                Err(ClientError::SequenceExhausted { worker_id: 7 })
            ));
        }
        // The learner has everything up to u64::MAX already.
        assert!(Sequencer::after(7, u64::MAX).next().is_err());
        let mut s = Sequencer::after(7, 3);
        s.skip_past(u64::MAX);
        assert!(s.next().is_err());
    }
}
