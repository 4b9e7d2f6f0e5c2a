//! A bench that cannot wait (docs/realtime.md): `concerto worker --realtime` flies its slots on
//! the wall clock against a learner slower than the bench on purpose (16 updates owed per
//! transition), once with the learner's pace (the learner falls behind: the worker must drop, not
//! wait) and once with `[learner] pace = "realtime"` (the learner answers at once and trains in
//! between: its achieved ratio falls below 16).
//!
//! Missed slot deadlines: the bench thread asks for real-time priority (SCHED_FIFO; the status
//! file says whether it got it). What this test guards is that the bench never *waits* for the
//! learner: a bench that waited for this learner (≈ 23 ms of updates owed per transition) would miss
//! nearly every one of its 20,000 slots. How few it misses otherwise depends on the machine's other
//! load, not on concerto: with priority, 0–1 were measured on an idle 2-core machine, 21 and 26 in
//! a CI run on a loaded one; without the privilege (an unprivileged container), 82–188. The
//! tolerance is 0.5 % (100) with priority and 2 % (400) without; docs/realtime.md reports the
//! measured counts. The test prints the count it saw.

use std::path::Path;
use std::time::{Duration, Instant};

use concerto_integration::*;
use serde_json::Value;

const SLOTS: u64 = 20_000;
const SLOT_SECS: f64 = 0.0005;

/// The worker's peak resident memory (VmHWM), kB, while it runs.
fn peak_rss_kb(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

fn config(dir: &Path, pace: &str) -> std::path::PathBuf {
    let p = dir.join("slow.toml");
    std::fs::write(
        &p,
        format!(
            "[sac]\nlearning_starts = 256\nreplay_capacity = 100000\nupdates_per_transition = 16\n\n[learner]\npublish_every_updates = 250\npace = \"{pace}\"\n"
        ),
    )
    .expect("config");
    p
}

struct Flown {
    status: Value,
    learner: Value,
    wall: f64,
    peak_rss_kb: u64,
}

/// One `--realtime` worker for [`SLOTS`] slots against an experiment of `pace`.
fn fly(name: &str, pace: &str, buffer_batches: u32) -> anyhow::Result<Flown> {
    let dir = scratch(name);
    let cfg = config(&dir, pace);
    let learner = start_learner(
        &dir.join("data"),
        free_port(),
        free_port(),
        3600.0,
        &dir.join("learner.log"),
    )?;
    let id = create_experiment(&learner.url, "rt", &cfg, 0)?;
    let status_file = dir.join("worker.json");
    let worker_metrics = free_port();
    let args: Vec<String> = [
        "worker",
        "--learner",
        &learner.url,
        "--experiment",
        &id,
        "--worker-id",
        "0",
        "--realtime",
        "--steps",
        &SLOTS.to_string(),
        "--batch",
        "32",
        "--buffer-batches",
        &buffer_batches.to_string(),
        "--status-file",
        &status_file.display().to_string(),
        "--metrics",
        &format!("127.0.0.1:{worker_metrics}"),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let t = Instant::now();
    let mut w = spawn("worker", &args, &dir.join("worker.log"))?;
    let pid = w.child.id();
    let mut peak = 0;
    let mut scraped = None;
    while w.running() && t.elapsed() < Duration::from_secs(120) {
        peak = peak.max(peak_rss_kb(pid).unwrap_or(0));
        if scraped.is_none() && t.elapsed() > Duration::from_secs(5) {
            scraped = scrape(worker_metrics).ok();
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        w.wait(Duration::from_secs(30))?,
        "the worker failed; see {}",
        dir.display()
    );
    let wall = t.elapsed().as_secs_f64();
    let m = scraped.expect("the worker's --metrics endpoint answered");
    for name in [
        "concerto_worker_missed_deadlines_total{",
        "concerto_worker_dropped_transitions_total{",
        "concerto_worker_buffer_fill_ratio{",
    ] {
        assert!(m.contains(name), "worker metrics lack {name}:\n{m}");
    }
    let status = read_json(&status_file)?;
    let learner_status = status_retry(&learner.url, &id, Duration::from_secs(10))?;
    println!(
        "{name}: worker {status}\nlearner {learner_status}\nwall {wall:.2} s, peak RSS {peak} kB"
    );
    Ok(Flown {
        status,
        learner: learner_status,
        wall,
        peak_rss_kb: peak,
    })
}

/// What both runs must show of the worker: its slots kept to the clock, bounded memory, and
/// every transition accounted for.
fn check_worker(f: &Flown, buffer_batches: u64) {
    let s = &f.status;
    assert_eq!(u(s, "env_steps"), SLOTS);
    let bench = s["bench_wall_seconds"].as_f64().unwrap_or(0.0);
    let due = SLOTS as f64 * SLOT_SECS;
    assert!(
        (bench - due).abs() <= 0.05 * due,
        "the bench flew {SLOTS} slots in {bench:.3} s; its clock says {due:.3} s"
    );
    assert!(
        f.wall < due + 15.0,
        "the worker process took {:.1} s for {due} s of bench time",
        f.wall
    );
    let missed = u(s, "missed_deadlines");
    let tolerance = if s["realtime_priority"] == true {
        SLOTS / 200
    } else {
        SLOTS / 50
    };
    assert!(
        missed <= tolerance,
        "{missed} missed slot deadlines (tolerance {tolerance}; realtime_priority {})",
        s["realtime_priority"]
    );
    assert!(
        f.peak_rss_kb < 256 * 1024,
        "worker peak RSS {} kB",
        f.peak_rss_kb
    );
    assert!(s["buffer_fill"].as_f64().unwrap_or(2.0) <= 1.0);
    assert!(u(s, "pending_batches") as u64 <= buffer_batches);
    let (handed, acked, pending, dropped) = (
        u(s, "handed_over_transitions"),
        u(s, "acked_transitions_this_run"),
        u(s, "pending_transitions"),
        u(s, "dropped_transitions"),
    );
    assert!(handed > 0);
    assert_eq!(
        dropped,
        handed - acked - pending - u(s, "rejected_transitions") - u(s, "unwanted_transitions"),
        "dropped = handed over − acknowledged − pending: {s}"
    );
    // Every batch the worker saw acknowledged is in the learner's ledger.
    let entry = f.learner["workers"]
        .as_array()
        .and_then(|ws| ws.iter().find(|w| u(w, "worker_id") == 0))
        .expect("worker 0 in the learner's ledger");
    assert_eq!(u(entry, "accepted_transitions"), u(s, "acked_transitions"));
    assert_eq!(u(entry, "accepted_transitions"), acked);
    assert!(u(entry, "last_sequence") >= u(s, "last_acked_sequence"));
    assert_eq!(u(&f.learner, "transitions_accepted"), acked);
}

#[test]
fn a_realtime_bench_drops_instead_of_waiting_for_a_learner_paced_learner() -> anyhow::Result<()> {
    let _g = serial();
    // The learner owes 16 updates per transition before it takes the next batch: far slower than
    // the bench. A small buffer fills within seconds.
    let f = fly("rt-learner-pace", "learner", 16)?;
    check_worker(&f, 16);
    let dropped = u(&f.status, "dropped_transitions");
    assert!(
        dropped > 0,
        "the learner was behind, so the surplus must have been dropped: {}",
        f.status
    );
    // The learner pace keeps its ratio for what it took.
    let r = f.learner["achieved_updates_per_transition"]
        .as_f64()
        .unwrap_or(0.0);
    assert!(r > 15.0, "learner pace achieved {r} of 16");
    Ok(())
}

#[test]
fn a_realtime_learner_answers_at_once_and_trains_in_between() -> anyhow::Result<()> {
    let _g = serial();
    let f = fly("rt-realtime-pace", "realtime", 1024)?;
    check_worker(&f, 1024);
    // Against a learner that answers at once, the whole process — registration, the first
    // policy, the slots, the flush — takes the bench's time.
    let due = SLOTS as f64 * SLOT_SECS;
    assert!(
        f.wall <= 1.05 * due,
        "the worker process took {:.2} s for {due} s of bench time",
        f.wall
    );
    let l = &f.learner;
    assert_eq!(l["pace"], "realtime");
    let r = l["achieved_updates_per_transition"].as_f64().unwrap_or(0.0);
    assert!(
        r > 0.0 && r < 16.0,
        "achieved updates per transition {r}: must be below the configured 16 and above 0"
    );
    assert!(u(l, "updates") > 0);
    assert!(l["lag_transitions"].as_f64().is_some());
    Ok(())
}
