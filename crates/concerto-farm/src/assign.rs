//! Which running experiment a `worker --farm` process flies next (`AssignWorker`): the largest
//! deficit of its `worker_share` over the workers it has, then the smallest load per share, then
//! the first in the caller's order (the registry lists by id). An answer is held for
//! [`ASSIGNMENT_HOLD`] ([`Holds`]), so workers that start together spread instead of all
//! choosing the same experiment before any of them has registered.

use std::time::{Duration, Instant};

/// How long an assignment to a farm worker counts before it registers (a worker registers within
/// a second of being assigned; its lease counts from then).
pub const ASSIGNMENT_HOLD: Duration = Duration::from_secs(5);

/// At most this many assignments are held per experiment: a client asking in a loop cannot grow
/// the list beyond what one hold period allows.
const MAX_HELD: usize = 4096;

/// One running, unfinished experiment as the rule sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Candidate {
    /// Its `worker_share` (workers wanted; at least 1).
    pub share: u32,
    /// Workers holding a lease now plus assignments still held ([`Holds::count`]).
    pub have: usize,
}

/// The index of the candidate that most needs a worker; `None` when there is none.
pub fn choose(candidates: impl IntoIterator<Item = Candidate>) -> Option<usize> {
    let mut best: Option<(i64, u64, usize)> = None;
    for (i, c) in candidates.into_iter().enumerate() {
        let share = i64::from(c.share.max(1));
        let have = i64::try_from(c.have).unwrap_or(i64::MAX);
        let deficit = share - have;
        // Per mille of the share taken: breaks ties between deficits.
        let load = (c.have as u64).saturating_mul(1000) / share as u64;
        let better = match best {
            None => true,
            Some((d, l, _)) => deficit > d || (deficit == d && load < l),
        };
        if better {
            best = Some((deficit, load, i));
        }
    }
    best.map(|(_, _, i)| i)
}

/// The assignments of one experiment not yet old enough to be forgotten.
#[derive(Debug, Default)]
pub struct Holds {
    at: Vec<Instant>,
}

impl Holds {
    /// Count a farm worker sent here at `now`.
    pub fn reserve(&mut self, now: Instant) {
        if self.at.len() < MAX_HELD {
            self.at.push(now);
        }
    }

    /// Assignments made within [`ASSIGNMENT_HOLD`] of `now` (older ones are forgotten).
    pub fn count(&mut self, now: Instant) -> usize {
        self.at
            .retain(|t| now.saturating_duration_since(*t) < ASSIGNMENT_HOLD);
        self.at.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(share: u32, have: usize) -> Candidate {
        Candidate { share, have }
    }

    #[test]
    fn the_largest_deficit_wins_then_the_lightest_load_then_the_first() {
        assert_eq!(choose([]), None);
        assert_eq!(choose([c(2, 1), c(4, 1)]), Some(1), "deficit 3 over 1");
        // Equal deficits (1): 1 of 2 is a lighter load than 3 of 4.
        assert_eq!(choose([c(4, 3), c(2, 1)]), Some(1));
        assert_eq!(
            choose([c(2, 0), c(2, 0)]),
            Some(0),
            "a tie goes to the first"
        );
        // Every experiment full: the one furthest below its share still gets the worker.
        assert_eq!(choose([c(1, 3), c(1, 1)]), Some(1));
        assert_eq!(choose([c(0, 0)]), Some(0), "a share of 0 counts as 1");
    }

    #[test]
    fn workers_assigned_together_spread_and_holds_lapse() {
        let t = Instant::now();
        let mut holds = [Holds::default(), Holds::default()];
        let mut sent = [0; 2];
        for _ in 0..4 {
            let cands: Vec<_> = holds.iter_mut().map(|h| c(2, h.count(t))).collect();
            let i = choose(cands).unwrap();
            holds[i].reserve(t);
            sent[i] += 1;
        }
        assert_eq!(sent, [2, 2]);
        assert_eq!(holds[0].count(t + ASSIGNMENT_HOLD), 0);
    }

    #[test]
    fn holds_are_bounded() {
        let t = Instant::now();
        let mut h = Holds::default();
        for _ in 0..MAX_HELD + 10 {
            h.reserve(t);
        }
        assert_eq!(h.count(t), MAX_HELD);
    }
}
