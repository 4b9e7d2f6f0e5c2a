//! One learner and several workers as real processes on 127.0.0.1: training, a worker killed with
//! SIGKILL, the learner killed with SIGKILL and restarted on its data directory, and the summary.json
//! shared with the embedded run.

use std::time::Duration;

use concerto_integration::*;
use serde_json::Value;

/// 1000 Hz PID baseline cost on 40hz-standard.
const PID_40HZ: f64 = 0.2486;

const SUMMARY_KEYS: [&str; 14] = [
    "best_avg_reward",
    "final_avg_reward",
    "eval_avg_reward",
    "steps_to_paper_target",
    "first500_mean_abs_error_deg",
    "last500_mean_abs_error_deg",
    "damage_events",
    "terminations",
    "env_steps",
    "updates",
    "wall_seconds",
    "updates_per_second",
    "seed",
    "condition",
];

fn keys(v: &Value) -> Vec<String> {
    let mut k: Vec<String> = v
        .as_object()
        .map(|o| o.keys().cloned().collect())
        .unwrap_or_default();
    k.sort();
    k
}

#[test]
fn three_workers_train_and_beat_pid() -> anyhow::Result<()> {
    let _g = serial();
    let dir = scratch("train");
    let cfg = small_config(&dir);
    let (port, mport) = (free_port(), free_port());
    let mut learner = start_learner(
        &dir.join("data"),
        port,
        mport,
        30.0,
        &dir.join("learner.log"),
    )?;
    let id = create_experiment(&learner.url, "train", &cfg, 0)?;
    let mut workers = (0..3)
        .map(|w| {
            spawn(
                &format!("worker{w}"),
                &worker_args(&learner.url, &id, w, 6000, &dir),
                &dir.join(format!("worker{w}.log")),
            )
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut versions = Vec::new();
    while workers.iter_mut().any(Proc::running) {
        if let Ok(s) = status(&learner.url, &id) {
            versions.push(u(&s, "policy_version"));
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    for w in &mut workers {
        assert!(
            w.wait(Duration::from_secs(60))?,
            "{} failed; see {}",
            w.name,
            dir.display()
        );
    }
    let s = status(&learner.url, &id)?;
    println!("learner status: {s}");
    let latest = u(&s, "policy_version");
    assert!(latest >= 3, "versions should increase: {versions:?}");
    assert!(
        versions.windows(2).all(|w| w[0] <= w[1]),
        "versions went back: {versions:?}"
    );
    let mut best = f64::INFINITY;
    let mut sum_acked = 0;
    for w in 0..3 {
        let st = read_json(&dir.join(format!("worker{w}.json")))?;
        let lag = u(&st, "max_version_lag");
        assert!(
            lag <= 5,
            "worker {w} ran a version {lag} behind the latest: {st}"
        );
        sum_acked += u(&st, "acked_transitions");
        let summary = read_json(&dir.join(format!("worker{w}")).join("summary.json"))?;
        assert_eq!(keys(&summary), {
            let mut k: Vec<String> = SUMMARY_KEYS.iter().map(|s| s.to_string()).collect();
            k.sort();
            k
        });
        best = best.min(summary["best_avg_reward"].as_f64().unwrap_or(f64::INFINITY));
    }
    assert_eq!(
        u(&s, "transitions_accepted"),
        sum_acked,
        "learner count vs workers' acknowledged counts"
    );
    assert!(
        best < PID_40HZ,
        "best running average cost {best} should beat the PID baseline {PID_40HZ}"
    );
    let m = scrape(learner.metrics_port)?;
    for name in [
        "concerto_transitions_accepted_total",
        "concerto_batches_rejected_total",
        "concerto_sac_updates_total",
        "concerto_policy_version",
        "concerto_avg_reward{",
        "concerto_replay_size",
    ] {
        assert!(m.contains(name), "metrics lack {name}:\n{m}");
    }

    // The embedded run writes the same kind of summary.json.
    let out = dir.join("embedded");
    cli(&[
        "train",
        "--steps",
        "600",
        "--config",
        &cfg.display().to_string(),
        "--out",
        &out.display().to_string(),
    ])?;
    let embedded = read_json(&out.join("summary.json"))?;
    let distributed = read_json(&dir.join("worker0").join("summary.json"))?;
    assert_eq!(keys(&embedded), keys(&distributed));
    learner.proc.sigterm();
    assert!(learner.proc.wait(Duration::from_secs(60))?);
    Ok(())
}

#[test]
fn killed_worker_loses_nothing_and_counts_nothing_twice() -> anyhow::Result<()> {
    let _g = serial();
    let dir = scratch("killworker");
    let cfg = small_config(&dir);
    let (port, mport) = (free_port(), free_port());
    let mut learner = start_learner(
        &dir.join("data"),
        port,
        mport,
        30.0,
        &dir.join("learner.log"),
    )?;
    let id = create_experiment(&learner.url, "kw", &cfg, 1)?;
    let mut workers = (0..3)
        .map(|w| {
            spawn(
                &format!("worker{w}"),
                &worker_args(&learner.url, &id, w, 5000, &dir),
                &dir.join(format!("worker{w}.log")),
            )
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let w0 = dir.join("worker0.json");
    assert!(wait_until(Duration::from_secs(60), || read_json(&w0)
        .map(|v| u(&v, "acked_transitions") > 300)
        .unwrap_or(false)));
    workers[0].kill9();
    let before: Vec<u64> = (1..3)
        .map(|w| {
            read_json(&dir.join(format!("worker{w}.json")))
                .map(|v| u(&v, "acked_transitions"))
                .unwrap_or(0)
        })
        .collect();
    // The others go on.
    assert!(wait_until(Duration::from_secs(60), || {
        (1..3).all(|w| {
            read_json(&dir.join(format!("worker{w}.json")))
                .map(|v| u(&v, "acked_transitions") > before[w as usize - 1])
                .unwrap_or(false)
        })
    }));
    // The killed bench comes back under the same id and finishes a short run.
    let mut again = spawn(
        "worker0-again",
        &worker_args(&learner.url, &id, 0, 1000, &dir),
        &dir.join("worker0-again.log"),
    )?;
    for w in workers.iter_mut().skip(1) {
        assert!(w.wait(Duration::from_secs(90))?, "{} failed", w.name);
    }
    assert!(
        again.wait(Duration::from_secs(90))?,
        "restarted worker failed"
    );
    let s = status(&learner.url, &id)?;
    let acked: u64 = (0..3)
        .map(|w| {
            read_json(&dir.join(format!("worker{w}.json")))
                .map(|v| u(&v, "acked_transitions"))
                .unwrap_or(0)
        })
        .sum();
    assert_eq!(u(&s, "transitions_accepted"), acked, "learner: {s}");
    let per_worker: u64 = s["workers"]
        .as_array()
        .map(|a| a.iter().map(|w| u(w, "accepted_transitions")).sum())
        .unwrap_or(0);
    assert_eq!(per_worker, acked);
    learner.proc.sigterm();
    assert!(learner.proc.wait(Duration::from_secs(60))?);
    Ok(())
}

#[test]
fn killed_learner_resumes_and_never_goes_back() -> anyhow::Result<()> {
    let _g = serial();
    let dir = scratch("killlearner");
    let cfg = small_config(&dir);
    let (port, mport) = (free_port(), free_port());
    let data = dir.join("data");
    let mut learner = start_learner(&data, port, mport, 1.0, &dir.join("learner.log"))?;
    let id = create_experiment(&learner.url, "kl", &cfg, 2)?;
    let mut workers = (0..2)
        .map(|w| {
            spawn(
                &format!("worker{w}"),
                &worker_args(&learner.url, &id, w, 7000, &dir),
                &dir.join(format!("worker{w}.log")),
            )
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut last = serde_json::json!({});
    assert!(
        wait_until(Duration::from_secs(60), || {
            status(&learner.url, &id)
                .map(|s| {
                    let ok = u(&s, "learner_step") > 1500 && u(&s, "policy_version") >= 3;
                    last = s;
                    ok
                })
                .unwrap_or(false)
        }),
        "learner did not train: {last}"
    );
    std::thread::sleep(Duration::from_millis(1500));
    let before = status(&learner.url, &id)?;
    learner.proc.kill9();
    std::thread::sleep(Duration::from_millis(500));
    let mut learner = start_learner(&data, port, mport, 1.0, &dir.join("learner2.log"))?;
    let after = status_retry(&learner.url, &id, Duration::from_secs(60))?;
    println!("before kill: {before}\nafter restart: {after}");
    assert!(
        u(&after, "policy_version") >= u(&before, "policy_version"),
        "versions went back"
    );
    assert!(
        u(&after, "learner_step") >= u(&before, "learner_step"),
        "learner step went back"
    );
    assert!(
        u(&after, "transitions_accepted") >= u(&before, "transitions_accepted"),
        "acknowledged transitions lost"
    );
    let mut prev = after.clone();
    for w in &mut workers {
        while w.running() {
            let s = status(&learner.url, &id)?;
            assert!(
                u(&s, "policy_version") >= u(&prev, "policy_version")
                    && u(&s, "learner_step") >= u(&prev, "learner_step")
            );
            prev = s;
            std::thread::sleep(Duration::from_millis(300));
        }
        assert!(w.wait(Duration::from_secs(90))?, "{} failed", w.name);
    }
    let s = status(&learner.url, &id)?;
    let mut acked = 0;
    for w in 0..2 {
        let st = read_json(&dir.join(format!("worker{w}.json")))?;
        assert!(
            u(&st, "reconnects") >= 1,
            "worker {w} never reconnected: {st}"
        );
        acked += u(&st, "acked_transitions");
    }
    assert_eq!(u(&s, "transitions_accepted"), acked, "learner {s}");
    learner.proc.sigterm();
    assert!(learner.proc.wait(Duration::from_secs(60))?);
    Ok(())
}
