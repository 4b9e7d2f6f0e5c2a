//! The bench thread of `concerto worker`: steps the simulated bench slot by slot, swaps in new
//! policies between slots and hands finished batches to the uploader, never waiting on the
//! network inside a slot.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::error::Result;
use concerto_client::{HandOver, PolicySlot, SlotClock};
use concerto_policy::{Batcher, RunMetrics};
use concerto_rollout::Worker;

use super::status::BenchCounters;

/// What the bench thread reports at the end.
pub struct BenchEnd {
    pub metrics: RunMetrics,
}

/// What the bench thread is given besides its worker.
pub struct SlotPlan {
    pub steps: u64,
    pub batch: usize,
    /// `Some` = `--pace realtime`: one slot per period of wall clock.
    pub realtime: Option<Duration>,
    pub target: Option<f64>,
}

/// Ask the kernel to run this thread before ordinary ones (SCHED_FIFO, priority 10), as a bench
/// controller's loop would run: on a machine whose cores the learner keeps busy, an ordinary
/// thread's wake-up can come several slots late. Without the privilege (CAP_SYS_NICE or an
/// rtprio limit) the bench runs at normal priority and says so; the loop sleeps every slot, so
/// it cannot hold a core, and the kernel's real-time throttling bounds it anyway.
fn raise_bench_priority() -> bool {
    let param = libc::sched_param { sched_priority: 10 };
    // SAFETY: sched_setscheduler reads `param` only; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        tracing::info!("bench thread: real-time priority (SCHED_FIFO 10)");
        true
    } else {
        tracing::warn!(
            "bench thread: no real-time priority ({}); slots may miss their deadline when the cores are busy",
            std::io::Error::last_os_error()
        );
        false
    }
}

/// The bench thread: steps the worker, swaps policies between slots, hands batches on.
pub fn bench_thread(
    mut w: Worker,
    plan: SlotPlan,
    slot: Arc<PolicySlot>,
    hand_over: HandOver,
    stop: Arc<AtomicBool>,
    counters: Arc<BenchCounters>,
) -> Result<BenchEnd> {
    let mut m = RunMetrics::new(plan.target);
    let mut batcher = Batcher::new(plan.batch)?;
    let mut buf = Vec::new();
    let mut have = 0u64;
    let mut step = 0u64;
    if plan.realtime.is_some() {
        counters
            .realtime_priority
            .store(raise_bench_priority(), Ordering::Relaxed);
    }
    let mut clock = plan.realtime.map(SlotClock::start);
    let started = Instant::now();
    let publish = |step: u64, clock: &Option<SlotClock>| {
        counters.env_steps.store(step, Ordering::Relaxed);
        let wall = u64::try_from(started.elapsed().as_micros()).unwrap_or(u64::MAX);
        counters.wall_micros.store(wall, Ordering::Relaxed);
        if let Some(c) = clock {
            counters
                .missed_deadlines
                .store(c.missed_deadlines(), Ordering::Relaxed);
        }
    };
    while (plan.steps == 0 || step < plan.steps) && !stop.load(Ordering::Relaxed) {
        if let Some(c) = &clock {
            c.wait_for_slot();
        }
        // Between slots: swap in a newer policy if one arrived.
        if let Some((p, v)) = slot.take_newer(have) {
            w.set_policy(p, v);
            have = v;
        }
        let report = w.step(&mut buf)?;
        m.record(report.cost, &report.errors, report.terminated);
        step += 1;
        for t in buf.drain(..) {
            if let Some(b) = batcher.push(t, &m)
                && !hand_over.push(b)
            {
                return Ok(BenchEnd { metrics: m });
            }
        }
        if let Some(c) = &mut clock {
            c.slot_done();
        }
        if step.is_multiple_of(256) {
            publish(step, &clock);
        }
    }
    publish(step, &clock);
    if let Some(b) = batcher.flush(&m) {
        hand_over.push_last(b);
    }
    Ok(BenchEnd { metrics: m })
}
