//! [`SlotClock`]: a control loop paced to the wall clock, one slot per period on an absolute
//! schedule (slot k starts at t₀ + k·period, so lateness never accumulates into drift), counting
//! the slots whose work ended after their deadline (t₀ + (k+1)·period). It is what a real bench's
//! loop does, and what `concerto worker --realtime` uses to stand in for one.
//!
//! It sleeps (no spinning: on a small machine the learner needs the other cores); a sleep may
//! overshoot by the kernel's timer slack (tens of microseconds), well inside a 0.5 ms slot.

use std::time::{Duration, Instant};

#[derive(Debug, Clone)]
pub struct SlotClock {
    start: Instant,
    period: Duration,
    slot: u64,
    missed: u64,
}

impl SlotClock {
    /// A clock whose slot 0 starts now.
    pub fn start(period: Duration) -> Self {
        SlotClock {
            start: Instant::now(),
            period,
            slot: 0,
            missed: 0,
        }
    }

    fn at(&self, slot: u64) -> Instant {
        // In u128 nanoseconds: no slot count overflows it.
        let nanos = self.period.as_nanos().saturating_mul(u128::from(slot));
        self.start + Duration::from_nanos(u64::try_from(nanos).unwrap_or(u64::MAX))
    }

    /// Wait for the current slot's start (returns at once if it has passed).
    pub fn wait_for_slot(&self) {
        let due = self.at(self.slot);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }

    /// The current slot's work is done: count it missed if its deadline has passed, move on.
    pub fn slot_done(&mut self) {
        self.slot += 1;
        if Instant::now() > self.at(self.slot) {
            self.missed += 1;
        }
    }

    /// Slots whose work ended after their deadline.
    pub fn missed_deadlines(&self) -> u64 {
        self.missed
    }

    /// Slots done.
    pub fn slots(&self) -> u64 {
        self.slot
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paces_to_the_schedule_and_counts_a_late_slot() {
        let mut c = SlotClock::start(Duration::from_millis(2));
        let t0 = Instant::now();
        for k in 0..10 {
            c.wait_for_slot();
            if k == 4 {
                // Work longer than two periods: this slot is late.
                std::thread::sleep(Duration::from_millis(5));
            }
            c.slot_done();
        }
        // Slot 9 cannot start before 18 ms; the late slot is caught up on schedule.
        assert!(t0.elapsed() >= Duration::from_millis(18));
        assert!(c.missed_deadlines() >= 1, "{}", c.missed_deadlines());
        assert_eq!(c.slots(), 10);
    }
}
