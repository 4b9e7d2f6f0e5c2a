//! A farm's workers against a real learner process: workers registered by name (no hand-numbering),
//! a second live process with a name in use refused, a restarted one resuming its sequence, and an
//! experiment with `max_env_steps` that finishes by itself (summary written, workers told).

use std::time::Duration;

use concerto_integration::*;
use serde_json::Value;

fn named_worker(url: &str, id: &str, name: &str, steps: u64, dir: &std::path::Path) -> Vec<String> {
    let mut a = vec![
        "worker".to_string(),
        "--learner".into(),
        url.into(),
        "--experiment".into(),
        id.into(),
        "--worker-name".into(),
        name.into(),
        "--batch".into(),
        "32".into(),
        "--status-file".into(),
        dir.join(format!("{name}.json")).display().to_string(),
    ];
    if steps > 0 {
        a.extend(["--steps".into(), steps.to_string()]);
    }
    a
}

/// A learner on free ports with its data in `dir/data` and no periodic checkpoints.
fn learner_in(dir: &std::path::Path) -> anyhow::Result<Learner> {
    start_learner(
        &dir.join("data"),
        free_port(),
        free_port(),
        3600.0,
        &dir.join("learner.log"),
    )
}

fn workers(v: &Value) -> Vec<Value> {
    v["workers"].as_array().cloned().unwrap_or_default()
}

fn by_name<'a>(ws: &'a [Value], name: &str) -> Option<&'a Value> {
    ws.iter().find(|w| w["worker_name"] == name)
}

#[test]
fn named_workers_get_their_own_ids_refuse_a_twin_and_resume_after_a_kill() -> anyhow::Result<()> {
    let _g = serial();
    let (dir, learner, id) = learner_with_experiment("farm-names", "names", 0, 3600.0)?;
    let url = learner.url.clone();
    let mut a = spawn(
        "a",
        &named_worker(&url, &id, "bench-a", 0, &dir),
        &dir.join("a.log"),
    )?;
    let mut b = spawn(
        "b",
        &named_worker(&url, &id, "bench-b", 0, &dir),
        &dir.join("b.log"),
    )?;
    let both_live = wait_until(Duration::from_secs(60), || {
        status(&url, &id).is_ok_and(|s| {
            let ws = workers(&s);
            ["bench-a", "bench-b"].iter().all(|n| {
                by_name(&ws, n)
                    .is_some_and(|w| w["live"] == true && u(w, "accepted_transitions") > 0)
            })
        })
    });
    assert!(
        both_live,
        "both named workers live with transitions: {:?}",
        status(&url, &id)
    );
    let s = status(&url, &id)?;
    let ws = workers(&s);
    let ida = u(by_name(&ws, "bench-a").unwrap(), "worker_id");
    let idb = u(by_name(&ws, "bench-b").unwrap(), "worker_id");
    assert_ne!(ida, idb, "two names, two worker ids");

    // A twin: a second process named bench-a while the first one streams.
    let out = std::process::Command::new(binary())
        .args(named_worker(&url, &id, "bench-a", 0, &dir))
        .output()?;
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the twin must be refused");
    assert!(
        err.contains("AlreadyExists") && err.contains("bench-a"),
        "the refusal says why: {err}"
    );

    // Kill bench-a: its lease is freed when its stream breaks; a restart resumes its sequence.
    a.kill9();
    assert!(
        wait_until(Duration::from_secs(20), || status(&url, &id).is_ok_and(
            |s| { by_name(&workers(&s), "bench-a").is_some_and(|w| w["live"] == false) }
        )),
        "bench-a's lease is freed after kill -9"
    );
    // Batches it had sent before it died may still be on their way into replay.
    std::thread::sleep(Duration::from_secs(2));
    let before = status(&url, &id)?;
    let wa = by_name(&workers(&before), "bench-a").unwrap().clone();
    let (seq0, acc0) = (u(&wa, "last_sequence"), u(&wa, "accepted_transitions"));
    let mut a2 = spawn(
        "a2",
        &named_worker(&url, &id, "bench-a", 0, &dir),
        &dir.join("a2.log"),
    )?;
    assert!(
        wait_until(Duration::from_secs(60), || status(&url, &id).is_ok_and(
            |s| {
                by_name(&workers(&s), "bench-a")
                    .is_some_and(|w| u(w, "accepted_transitions") > acc0 && w["live"] == true)
            }
        )),
        "the restarted bench-a goes on"
    );
    let after = status(&url, &id)?;
    let ws = workers(&after);
    assert_eq!(ws.len(), 2, "no third worker id: {ws:?}");
    assert_eq!(u(by_name(&ws, "bench-a").unwrap(), "worker_id"), ida);
    let log = std::fs::read_to_string(dir.join("a2.log"))?;
    assert!(
        log.contains(&format!("worker_id={ida} last_sequence={seq0}")),
        "resumed right after sequence {seq0}: {log}"
    );
    let metrics = scrape(learner.metrics_port)?;
    let dups: f64 = metrics
        .lines()
        .find(|l| l.starts_with("concerto_batches_duplicate_total{"))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    assert_eq!(dups, 0.0, "nothing was sent twice");
    // The name map is durable: workers.json lists both.
    let names = read_json(&dir.join("data/experiments").join(&id).join("workers.json"))?;
    assert_eq!(names["names"]["bench-a"], ida);
    assert_eq!(names["names"]["bench-b"], idb);
    a2.sigterm();
    b.sigterm();
    a2.wait(Duration::from_secs(20))?;
    b.wait(Duration::from_secs(20))?;
    Ok(())
}

#[test]
fn an_experiment_with_max_env_steps_finishes_by_itself() -> anyhow::Result<()> {
    let _g = serial();
    let dir = scratch("farm-finish");
    let cfg = small_config(&dir);
    let learner = learner_in(&dir)?;
    let url = learner.url.clone();
    let cfgs = cfg.display().to_string();
    // A randomised experiment (docs/robustness.md): each worker flies its own draw.
    let realism = dir.join("mix.toml");
    std::fs::write(
        &realism,
        "angle_noise_deg = [0.0, 0.2]\nactuation_delay_steps = [0, 1]\n[perturb]\nj_motor = 0.1\n",
    )?;
    let realisms = realism.display().to_string();
    let t = std::time::Instant::now();
    loop {
        match cli(&[
            "experiment",
            "create",
            "--learner",
            &url,
            "--id",
            "short",
            "--config",
            &cfgs,
            "--condition",
            "40hz-standard",
            "--max-env-steps",
            "3000",
            "--realism",
            &realisms,
        ]) {
            Ok(_) => break,
            Err(e) if t.elapsed() > Duration::from_secs(30) => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
    // Two unbounded workers: they stop by themselves when the learner says the experiment is done.
    let mut ws: Vec<Proc> = ["f1", "f2"]
        .iter()
        .map(|n| {
            spawn(
                n,
                &named_worker(&url, "short", n, 0, &dir),
                &dir.join(format!("{n}.log")),
            )
        })
        .collect::<anyhow::Result<_>>()?;
    for w in &mut ws {
        assert!(
            w.wait(Duration::from_secs(120))?,
            "an unbounded worker exits once the experiment is finished"
        );
    }
    let s = status(&url, "short")?;
    assert_eq!(s["state"], "finished", "{s}");
    let steps = u(&s, "env_steps");
    // The batch that crossed the line is the last one taken: at most a batch beyond the end.
    assert!((3000..4000).contains(&steps), "env steps {steps}");
    let exp = dir.join("data/experiments/short");
    let summary = read_json(&exp.join("summary.json"))?;
    assert_eq!(
        u(&summary, "env_steps"),
        steps,
        "summary.json counts what the learner took"
    );
    assert_eq!(summary["condition"], "40hz-standard");
    assert!(summary["eval_avg_reward"].as_f64().is_some(), "{summary}");
    let lineage = read_json(&exp.join("lineage.json"))?;
    assert!(
        !lineage.as_array().unwrap().is_empty(),
        "lineage.json lists the versions"
    );
    for n in ["f1", "f2"] {
        let st = read_json(&dir.join(format!("{n}.json")))?;
        assert_eq!(st["experiment_finished"], true, "{n}: {st}");
    }
    let draw = |n: &str| -> anyhow::Result<String> {
        let log = std::fs::read_to_string(dir.join(format!("{n}.log")))?;
        Ok(log
            .lines()
            .find(|l| l.contains("draw of the experiment's bench distribution"))
            .map(|l| l.split("bench=").nth(1).unwrap_or_default().to_string())
            .unwrap_or_default())
    };
    let (d1, d2) = (draw("f1")?, draw("f2")?);
    assert!(d1.contains("seed") && d2.contains("seed"), "{d1} / {d2}");
    assert_ne!(d1, d2, "two workers, two benches");
    // A worker that joins later is told at once, and exits 0.
    let out = std::process::Command::new(binary())
        .args(named_worker(&url, "short", "late", 0, &dir))
        .output()?;
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("is finished"));
    let metrics = scrape(learner.metrics_port)?;
    assert!(
        metrics.contains("concerto_experiments{state=\"finished\"} 1"),
        "{metrics}"
    );
    Ok(())
}

#[test]
fn a_farm_file_is_applied_once_and_farm_workers_run_it_to_the_end() -> anyhow::Result<()> {
    let _g = serial();
    let dir = scratch("farm-apply");
    let learner = learner_in(&dir)?;
    let url = learner.url.clone();
    let farm = workspace().join("deploy/farms/smoke.toml");
    let farm = farm.display().to_string();
    let apply = |file: &str| {
        std::process::Command::new(binary())
            .args(["experiment", "apply", "--learner", &url, file])
            .output()
    };
    let t = std::time::Instant::now();
    let first = loop {
        let o = apply(&farm)?;
        if o.status.success() || t.elapsed() > Duration::from_secs(30) {
            break o;
        }
        std::thread::sleep(Duration::from_millis(300));
    };
    let out = String::from_utf8_lossy(&first.stdout).to_string();
    assert!(
        first.status.success(),
        "{out}{}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert!(out.contains("4 created, 0 unchanged, 0 refused"), "{out}");
    let again = apply(&farm)?;
    let out = String::from_utf8_lossy(&again.stdout).to_string();
    assert!(
        again.status.success() && out.contains("0 created, 4 unchanged, 0 refused"),
        "{out}"
    );
    // The same ids with another length: refused, and the learner keeps the first specs.
    let changed = dir.join("changed.toml");
    std::fs::write(
        &changed,
        std::fs::read_to_string(workspace().join("deploy/farms/smoke.toml"))?
            .replace("max_env_steps = 4000", "max_env_steps = 5000"),
    )?;
    let refused = apply(&changed.display().to_string())?;
    let out = String::from_utf8_lossy(&refused.stdout).to_string();
    assert!(!refused.status.success(), "{out}");
    assert!(
        out.contains("0 created, 0 unchanged, 4 refused") && out.contains("AlreadyExists"),
        "{out}"
    );

    // Two farm workers: each is given the experiment that most needs one, moves on when it
    // finishes, and exits 0 when the farm has finished.
    let mut ws: Vec<Proc> = ["fa", "fb"]
        .iter()
        .map(|n| {
            let args: Vec<String> = [
                "worker",
                "--learner",
                &url,
                "--farm",
                "--worker-name",
                n,
                "--batch",
                "32",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect();
            spawn(n, &args, &dir.join(format!("{n}.log")))
        })
        .collect::<anyhow::Result<_>>()?;
    for w in &mut ws {
        assert!(
            w.wait(Duration::from_secs(240))?,
            "a farm worker exits 0 once the farm is done"
        );
    }
    for n in ["fa", "fb"] {
        let log = std::fs::read_to_string(dir.join(format!("{n}.log")))?;
        assert!(log.contains("the farm has finished"), "{n}: {log}");
    }
    let rows: Value =
        serde_json::from_str(&cli(&["experiment", "list", "--learner", &url, "--json"])?)?;
    let rows = rows.as_array().cloned().unwrap_or_default();
    assert_eq!(rows.len(), 4, "{rows:?}");
    for r in &rows {
        let id = r["experiment_id"].as_str().unwrap_or_default();
        assert_eq!(r["state"], "finished", "{r}");
        assert_eq!(r["max_env_steps"], 4000, "the first spec was kept: {r}");
        let summary = read_json(&dir.join("data/experiments").join(id).join("summary.json"))?;
        assert_eq!(
            u(&summary, "env_steps"),
            u(r, "env_steps"),
            "{id}: list and summary agree"
        );
        assert_eq!(summary["condition"], r["condition"], "{id}");
        assert_eq!(summary["best_avg_reward"], r["best_avg_reward"], "{id}");
        assert!(
            r["pid_1000hz_cost"].as_f64().is_some_and(|c| c > 0.0),
            "{r}"
        );
    }
    let table = cli(&["experiment", "list", "--learner", &url])?;
    assert_eq!(
        table.lines().count(),
        5,
        "a header and one row each:\n{table}"
    );
    assert!(
        table.lines().skip(1).all(|l| l.ends_with("finished")),
        "{table}"
    );
    // The paper's tables straight out of the farm: `concerto report` on the learner's data.
    let data = dir.join("data").display().to_string();
    let md = cli(&["report", "--runs", &data])?;
    for r in &rows {
        let best = r["best_avg_reward"].as_f64().unwrap_or(f64::NAN);
        assert!(
            md.contains(&format!("{best:.4}")),
            "report shows {} best {best:.4}:\n{md}",
            r["experiment_id"]
        );
    }
    // A farm's runs end a batch past max_env_steps, differently per run: still one row per
    // condition, both seeds in it.
    for c in ["20hz-standard", "40hz-standard"] {
        assert!(
            md.lines()
                .any(|l| l.starts_with(&format!("| {c} |")) && l.contains("n=2")),
            "one Table 3 row for both seeds of {c}:\n{md}"
        );
    }
    Ok(())
}
