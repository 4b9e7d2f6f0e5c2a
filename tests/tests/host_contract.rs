//! What a bench host is told and how the learner counts it (docs/bench-host.md), against a real
//! learner and real `concerto worker` / `concerto simulate` processes:
//!
//! 1. `a_restarted_host_continues_the_count_and_the_end_is_exact` — an experiment of
//!    `max_env_steps = 6000`; a named worker flies 3,000 steps and exits; the same name flies
//!    again without `--steps`: it continues from `RegisterResponse.env_steps`, flies exactly the
//!    3,000 left, and the experiment ends at exactly 6,000.
//! 2. `simulate_flies_a_learner_experiment_as_its_workers_do` — `simulate --policy` on a learner's
//!    experiment directory: while the learner runs, it says the store is held by a running
//!    process; once the learner is stopped, it flies the experiment's own supervisor threshold
//!    and its partner's derivative filter (read from experiment.json), not the defaults.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result};
use concerto_integration::*;

fn cfg(dir: &Path, name: &str, toml: &str) -> Result<std::path::PathBuf> {
    let p = dir.join(name);
    std::fs::write(&p, toml)?;
    Ok(p)
}

fn named_worker(url: &str, id: &str, name: &str, steps: Option<u64>, status: &Path) -> Vec<String> {
    let mut a: Vec<String> = [
        "worker",
        "--learner",
        url,
        "--experiment",
        id,
        "--worker-name",
        name,
        "--batch",
        "32",
        "--status-file",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    a.push(status.display().to_string());
    if let Some(s) = steps {
        a.push("--steps".into());
        a.push(s.to_string());
    }
    a
}

#[test]
fn a_restarted_host_continues_the_count_and_the_end_is_exact() -> Result<()> {
    let _g = serial();
    let dir = scratch("host-restart");
    let learner = start_learner(
        &dir.join("data"),
        free_port(),
        free_port(),
        600.0,
        &dir.join("learner.log"),
    )?;
    let c = small_config(&dir);
    let id = cli_when_up(&[
        "experiment",
        "create",
        "--learner",
        &learner.url,
        "--id",
        "restart",
        "--config",
        &c.display().to_string(),
        "--condition",
        "40hz-standard",
        "--max-env-steps",
        "6000",
    ])?;
    let first = dir.join("first.json");
    let mut w = spawn(
        "worker-first",
        &named_worker(&learner.url, &id, "bench-a", Some(3000), &first),
        &dir.join("first.log"),
    )?;
    assert!(
        w.wait(Duration::from_secs(120))?,
        "the first worker process failed"
    );
    let s = status(&learner.url, &id)?;
    assert_eq!(u(&s, "env_steps"), 3000, "after the first process: {s}");

    let second = dir.join("second.json");
    let mut w = spawn(
        "worker-second",
        &named_worker(&learner.url, &id, "bench-a", None, &second),
        &dir.join("second.log"),
    )?;
    assert!(
        w.wait(Duration::from_secs(120))?,
        "the second worker process failed"
    );
    let ws = read_json(&second)?;
    assert_eq!(
        u(&ws, "env_steps"),
        3000,
        "the second process flies what the experiment had left: {ws}"
    );
    let s = status(&learner.url, &id)?;
    assert_eq!(
        u(&s, "env_steps"),
        6000,
        "the experiment ends exactly at its max_env_steps: {s}"
    );
    assert_eq!(s["state"], "finished", "{s}");
    Ok(())
}

/// Rows of a `simulate --trace` whose slot owner is `who`.
fn owned_by(trace: &Path, who: &str) -> Result<usize> {
    let text = std::fs::read_to_string(trace).with_context(|| trace.display().to_string())?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("empty trace")?.split(',').collect();
    let col = header
        .iter()
        .position(|c| *c == "owner")
        .context("no owner column")?;
    Ok(lines.filter(|l| l.split(',').nth(col) == Some(who)).count())
}

#[test]
fn simulate_flies_a_learner_experiment_as_its_workers_do() -> Result<()> {
    let _g = serial();
    let dir = scratch("host-simulate");
    let data = dir.join("data");
    let mut learner = start_learner(
        &data,
        free_port(),
        free_port(),
        600.0,
        &dir.join("learner.log"),
    )?;
    // A tight supervisor (5°: the untrained policy trips it) with a filtered partner, and the
    // same without the filter.
    for (id, toml) in [
        (
            "tight-filtered",
            "[rollout]\nsupervisor_deg = 5.0\nclassical_derivative_filter = 4\n",
        ),
        ("tight", "[rollout]\nsupervisor_deg = 5.0\n"),
    ] {
        let c = cfg(&dir, &format!("{id}.toml"), toml)?;
        create_experiment(&learner.url, id, &c, 0)?;
    }
    let exp = |id: &str| data.join("experiments").join(id).display().to_string();
    let trace = |id: &str| dir.join(format!("{id}.csv"));
    let fly = |id: &str| {
        cli(&[
            "simulate",
            "--condition",
            "40hz-standard",
            "--policy",
            &exp(id),
            "--version",
            "1",
            "--steps",
            "2000",
            "--trace",
            &trace(id).display().to_string(),
            "--json",
        ])
    };
    let held = fly("tight").expect_err("the store is held by the running learner");
    assert!(
        format!("{held:#}").contains("open in a running process"),
        "the error says why: {held:#}"
    );
    learner.proc.kill9();
    for id in ["tight-filtered", "tight"] {
        fly(id)?;
    }
    let overridden = owned_by(&trace("tight"), "supervisor")?;
    assert!(
        overridden > 0,
        "the experiment's 5° supervisor overrides the untrained policy (the default 60° would not)"
    );
    // One actor in both (same seed, same network): what differs below is the partner.
    let obs = dir.join("obs.csv");
    std::fs::write(&obs, format!("{}\n", vec!["0.1"; 36].join(",")))?;
    let act = |id: &str| {
        cli(&[
            "policy",
            "act",
            &exp(id),
            "1",
            "--obs",
            &obs.display().to_string(),
        ])
    };
    assert_eq!(
        act("tight-filtered")?,
        act("tight")?,
        "version 1 is the same actor"
    );
    let a = std::fs::read_to_string(trace("tight-filtered"))?;
    let b = std::fs::read_to_string(trace("tight"))?;
    assert_ne!(
        a, b,
        "the experiment's derivative filter changes the partner's torques"
    );
    Ok(())
}
