//! The uploader's `max_version_lag`, in bounded memory: the largest lag over the most recent
//! half of the acknowledgements (the start of a run, before the first publications reach the
//! host, does not count), but never over more than the last [`LAG_WINDOW`] of them, so that an
//! unbounded run keeps a fixed-size record and a fixed cost per acknowledgement.

use std::collections::VecDeque;

/// At most this many recent lags are kept (8 KiB); runs of up to twice as many acknowledgements
/// see exactly "the second half".
pub const LAG_WINDOW: usize = 1024;

/// Recent `latest − version that produced the batch` values.
#[derive(Debug, Clone)]
pub struct LagWindow {
    recent: VecDeque<u64>,
    cap: usize,
    /// Lags recorded since the start (saturating: only its half is used).
    seen: u64,
}

impl Default for LagWindow {
    fn default() -> Self {
        Self::with_capacity(LAG_WINDOW)
    }
}

impl LagWindow {
    /// A window of at most `cap` (≥ 1) lags.
    pub fn with_capacity(cap: usize) -> Self {
        let cap = cap.max(1);
        Self {
            recent: VecDeque::with_capacity(cap),
            cap,
            seen: 0,
        }
    }

    pub fn push(&mut self, lag: u64) {
        if self.recent.len() == self.cap {
            self.recent.pop_front();
        }
        self.recent.push_back(lag);
        self.seen = self.seen.saturating_add(1);
    }

    /// The largest of the last `min(⌈seen / 2⌉, cap)` lags (0 before the first).
    pub fn max(&self) -> u64 {
        let half = usize::try_from(self.seen - self.seen / 2).unwrap_or(usize::MAX);
        let take = half.min(self.recent.len());
        self.recent
            .iter()
            .rev()
            .take(take)
            .copied()
            .max()
            .unwrap_or(0)
    }

    /// Lags kept (at most the capacity).
    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.recent.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_second_half_while_short() {
        let mut w = LagWindow::default();
        assert_eq!(w.max(), 0);
        // What the unbounded record gave: max of lags[len / 2..].
        let lags = [9, 1, 0, 2, 1, 0, 0];
        for (i, &l) in lags.iter().enumerate() {
            w.push(l);
            let seen = &lags[..=i];
            let want = seen[seen.len() / 2..].iter().copied().max().unwrap();
            assert_eq!(w.max(), want, "after {} lags", i + 1);
        }
    }

    #[test]
    fn bounded_over_an_unbounded_run() {
        let mut w = LagWindow::with_capacity(8);
        for _ in 0..100_000 {
            w.push(1);
        }
        assert_eq!(w.len(), 8, "the record does not grow");
        w.push(5);
        assert_eq!(w.max(), 5);
        for _ in 0..7 {
            w.push(2);
        }
        assert_eq!(w.max(), 5, "still inside the window");
        w.push(2);
        assert_eq!(w.max(), 2, "an old lag leaves the window");
        assert_eq!(w.len(), 8);
    }
}
