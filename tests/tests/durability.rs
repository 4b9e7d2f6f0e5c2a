//! Durability by fault injection, against the real learner binary and its files on disk:
//!
//! - every file kind of an experiment damaged in turn (a flipped byte in the middle, a
//!   truncation, a deletion): that experiment is listed `damaged` with the file named and
//!   answers FAILED_PRECONDITION, the other experiment serves with everything it had, and
//!   `learner repair` says what it drops (and repairs what can be repaired in place);
//! - the learner killed (kill -9) at random moments of ingestion and checkpoints: every
//!   transition a worker saw acknowledged is there after the restart;
//! - the learner killed at random moments of `CreateExperiment`: the experiment is then absent
//!   or complete, and creating it again converges;
//! - generated experiment ids never repeat across a restart.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use concerto_integration::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::Value;

fn list(url: &str) -> anyhow::Result<Vec<Value>> {
    let out = cli(&["experiment", "list", "--learner", url, "--json"])?;
    Ok(serde_json::from_str(&out)?)
}

/// The experiment list once the learner has restored every experiment (until then, some rows
/// say `restoring`).
fn list_retry(url: &str) -> anyhow::Result<Vec<Value>> {
    let t = Instant::now();
    loop {
        match list(url) {
            Ok(v) if v.iter().all(|r| r["state"] != "restoring") => return Ok(v),
            Ok(v) if t.elapsed() > Duration::from_secs(60) => {
                anyhow::bail!("still restoring: {v:?}")
            }
            Err(e) if t.elapsed() > Duration::from_secs(60) => return Err(e),
            _ => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

fn row<'a>(rows: &'a [Value], id: &str) -> &'a Value {
    rows.iter()
        .find(|r| r["experiment_id"] == id)
        .unwrap_or_else(|| panic!("no row {id} in {rows:?}"))
}

/// `concerto learner repair`: (success, stdout + stderr).
fn repair(data: &Path, id: &str, yes: bool) -> (bool, String) {
    let mut args = vec![
        "learner".to_string(),
        "repair".into(),
        "--data".into(),
        data.display().to_string(),
        "--experiment".into(),
        id.into(),
    ];
    if yes {
        args.push("--yes".into());
    }
    let out = Command::new(binary())
        .args(&args)
        .output()
        .expect("repair runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), t).unwrap();
        }
    }
}

fn flip_middle(p: &Path) {
    let mut b = std::fs::read(p).unwrap();
    let i = b.len() / 2;
    b[i] ^= 0x10;
    std::fs::write(p, b).unwrap();
}

fn truncate_half(p: &Path) {
    let len = std::fs::metadata(p).unwrap().len();
    std::fs::File::options()
        .write(true)
        .open(p)
        .unwrap()
        .set_len(len / 2)
        .unwrap();
}

/// The newest write-ahead-log segment holding records (the largest file in `wal/`).
fn wal_segment(exp: &Path) -> PathBuf {
    let mut v: Vec<(u64, PathBuf)> = std::fs::read_dir(exp.join("wal"))
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (e.metadata().unwrap().len(), e.path())
        })
        .collect();
    v.sort();
    let (len, p) = v.pop().expect("a log segment");
    assert!(len > 1000, "the log holds records: {}", p.display());
    p
}

fn replay_segment(exp: &Path) -> PathBuf {
    std::fs::read_dir(exp.join("checkpoint"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "seg"))
        .expect("a replay segment")
}

/// A data directory with experiments `victim` and `bystander`, each with a checkpointed replay
/// segment and acknowledged batches in its write-ahead log, left by a kill -9. Returns it with
/// the bystander's status.
fn template(dir: &Path) -> anyhow::Result<(PathBuf, Value)> {
    let cfg = small_config(dir);
    let data = dir.join("template");
    let (port, mport) = (free_port(), free_port());
    let mut learner = start_learner(&data, port, mport, 3600.0, &dir.join("t1.log"))?;
    for (id, seed) in [("victim", 1), ("bystander", 2)] {
        create_experiment(&learner.url, id, &cfg, seed)?;
    }
    let run = |learner: &Learner, round: u32| -> anyhow::Result<()> {
        let mut ws = Vec::new();
        for (w, id) in ["victim", "bystander"].iter().enumerate() {
            let wd = dir.join(format!("w{round}{w}"));
            std::fs::create_dir_all(&wd)?;
            ws.push(spawn(
                &format!("worker-{id}"),
                &worker_args(&learner.url, id, 0, 1200, &wd),
                &wd.join("worker.log"),
            )?);
        }
        for mut w in ws {
            assert!(w.wait(Duration::from_secs(120))?, "{} failed", w.name);
        }
        Ok(())
    };
    run(&learner, 0)?;
    // A restart replays the log and checkpoints it: the replay rows go into a segment.
    learner.proc.kill9();
    let mut learner = start_learner(&data, port, mport, 3600.0, &dir.join("t2.log"))?;
    status_retry(&learner.url, "victim", Duration::from_secs(60))?;
    run(&learner, 1)?;
    let bystander = status(&learner.url, "bystander")?;
    learner.proc.kill9();
    Ok((data, bystander))
}

#[test]
fn every_damaged_file_is_named_the_others_serve_and_repair_says_what_it_drops() -> anyhow::Result<()>
{
    let _g = serial();
    let dir = scratch("damage");
    let (template, bystander) = template(&dir)?;
    let exp = |data: &Path| data.join("experiments").join("victim");
    type Damage = fn(&Path);
    let delete: Damage = |p| {
        if p.is_dir() {
            std::fs::remove_dir_all(p).unwrap()
        } else {
            std::fs::remove_file(p).unwrap()
        }
    };
    // (file, how, damaged name in the reason, repairable in place)
    let cases: Vec<(&str, &str, Damage, bool)> = vec![
        ("experiment.json", "flip", flip_middle, true),
        ("experiment.json", "truncate", truncate_half, true),
        ("experiment.json", "delete", delete, true),
        ("workers.json", "flip", flip_middle, true),
        ("workers.json", "truncate", truncate_half, true),
        ("workers.json", "delete", delete, true),
        ("checkpoint/state.bin", "flip", flip_middle, false),
        ("checkpoint/state.bin", "truncate", truncate_half, false),
        ("checkpoint/state.bin", "delete", delete, false),
        ("replay", "flip", flip_middle, false),
        ("replay", "truncate", truncate_half, false),
        ("replay", "delete", delete, false),
        ("wal", "flip", flip_middle, true),
        ("policies", "delete", delete, false),
    ];
    for (i, (file, how, damage, repairable)) in cases.into_iter().enumerate() {
        let what = format!("{file} {how}");
        let data = dir.join(format!("case{i}"));
        copy_dir(&template, &data);
        let path = match file {
            "replay" => replay_segment(&exp(&data)),
            "wal" => wal_segment(&exp(&data)),
            f => exp(&data).join(f),
        };
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        damage(&path);
        let (port, mport) = (free_port(), free_port());
        let log = dir.join(format!("case{i}.log"));
        let mut learner = start_learner(&data, port, mport, 3600.0, &log)?;
        let rows = list_retry(&learner.url)?;
        let v = row(&rows, "victim");
        let reason = v["reason"].as_str().unwrap_or_default();
        assert_eq!(v["state"], "damaged", "{what}: {v}");
        assert!(
            reason.contains(&name),
            "{what}: the reason names {name}: {reason}"
        );
        if file == "wal" {
            assert!(reason.contains("at byte"), "{what}: the offset: {reason}");
        }
        let refused = status(&learner.url, "victim").unwrap_err().to_string();
        assert!(
            refused.contains("is damaged") && refused.contains("repair"),
            "{what}: {refused}"
        );
        // The other experiment serves with everything it had.
        let b = status(&learner.url, "bystander")?;
        for k in [
            "transitions_accepted",
            "replay_size",
            "learner_step",
            "policy_version",
        ] {
            assert_eq!(u(&b, k), u(&bystander, k), "{what}: bystander's {k}");
        }
        // A served experiment's store is the running learner's: repair refuses to touch it.
        let (ok, out) = repair(&data, "bystander", false);
        assert!(!ok && out.contains("stop the learner"), "{what}: {out}");
        learner.proc.kill9();
        let (ok, out) = repair(&data, "victim", false);
        println!("{what}: repair says:\n{out}");
        assert!(out.contains(&name), "{what}: repair names {name}: {out}");
        assert!(
            out.contains("repair:"),
            "{what}: repair says what it would do: {out}"
        );
        if !repairable {
            assert!(
                !ok && out.contains("cannot be repaired in place"),
                "{what}: {out}"
            );
            continue;
        }
        assert!(ok && out.contains("--yes"), "{what}: {out}");
        if file == "wal" {
            assert!(
                out.contains("drops") && out.contains("transitions"),
                "{what}: {out}"
            );
        }
        let (ok, out) = repair(&data, "victim", true);
        assert!(ok && out.contains("repaired"), "{what}: {out}");
        let mut learner = start_learner(&data, port, mport, 3600.0, &log.with_extension("2.log"))?;
        let s = status_retry(&learner.url, "victim", Duration::from_secs(60))?;
        assert!(
            u(&s, "transitions_accepted") > 0,
            "{what}: after repair {s}"
        );
        learner.proc.kill9();
        let (ok, out) = repair(&data, "victim", false);
        assert!(ok && out.contains("no damage found"), "{what}: {out}");
    }
    Ok(())
}

#[test]
fn a_learner_killed_at_random_moments_keeps_every_acknowledged_transition() -> anyhow::Result<()> {
    let _g = serial();
    let dir = scratch("crashpoints");
    let cfg = small_config(&dir);
    let data = dir.join("data");
    let (port, mport) = (free_port(), free_port());
    // Checkpoints every half second: kills land in ingestion and in checkpoints alike.
    let mut learner = start_learner(&data, port, mport, 0.5, &dir.join("learner0.log"))?;
    let id = create_experiment(&learner.url, "crash", &cfg, 5)?;
    let mut worker = spawn(
        "worker",
        &worker_args(&learner.url, &id, 0, 10_000_000, &dir),
        &dir.join("worker.log"),
    )?;
    let status_file = dir.join("worker0.json");
    let mut rng = StdRng::seed_from_u64(7);
    let t = Instant::now();
    let mut rounds = 0;
    while rounds < 50 && t.elapsed() < Duration::from_secs(600) {
        std::thread::sleep(Duration::from_millis(rng.random_range(200..900)));
        learner.proc.kill9();
        // The worker writes its status on every acknowledgement; then freeze it.
        std::thread::sleep(Duration::from_millis(400));
        let pid = worker.child.id().to_string();
        Command::new("kill").args(["-STOP", &pid]).status()?;
        let acked = u(&read_json(&status_file)?, "acked_transitions");
        learner = start_learner(
            &data,
            port,
            mport,
            0.5,
            &dir.join(format!("learner{}.log", rounds + 1)),
        )?;
        let s = status_retry(&learner.url, &id, Duration::from_secs(60))?;
        let ledger = s["workers"]
            .as_array()
            .and_then(|w| w.iter().find(|w| w["worker_id"] == 0))
            .map_or(0, |w| u(w, "accepted_transitions"));
        assert!(
            ledger >= acked,
            "round {rounds}: the worker saw {acked} transitions acknowledged, the restarted learner has {ledger}"
        );
        Command::new("kill").args(["-CONT", &pid]).status()?;
        rounds += 1;
    }
    assert!(rounds >= 20, "only {rounds} rounds in the time bound");
    let s = status(&learner.url, &id)?;
    assert!(u(&s, "transitions_accepted") > 0, "{s}");
    worker.kill9();
    learner.proc.kill9();
    println!(
        "{rounds} kill -9 rounds, {} transitions at the end",
        u(&s, "transitions_accepted")
    );
    Ok(())
}

#[test]
fn a_learner_killed_during_create_leaves_the_experiment_absent_or_complete() -> anyhow::Result<()> {
    let _g = serial();
    let dir = scratch("createcrash");
    let cfg = small_config(&dir);
    let data = dir.join("data");
    let (port, mport) = (free_port(), free_port());
    let mut learner = start_learner(&data, port, mport, 3600.0, &dir.join("learner.log"))?;
    list_retry(&learner.url)?;
    // How long one creation takes here: kills are spread over it.
    let t = Instant::now();
    create_experiment(&learner.url, "timing", &cfg, 1)?;
    let span = t.elapsed().as_millis() as u64 + 50;
    let mut rng = StdRng::seed_from_u64(3);
    let mut seen = (0, 0);
    for round in 0..12 {
        let id = format!("c{round}");
        let args: Vec<String> = [
            "experiment",
            "create",
            "--learner",
            &learner.url,
            "--id",
            &id,
            "--config",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([
            cfg.display().to_string(),
            "--seed".into(),
            "9".into(),
            "--condition".into(),
            "40hz-standard".into(),
        ])
        .collect();
        let mut c = spawn("create", &args, &dir.join(format!("create{round}.log")))?;
        std::thread::sleep(Duration::from_millis(rng.random_range(0..span)));
        learner.proc.kill9();
        let _ = c.wait(Duration::from_secs(30));
        learner = start_learner(
            &data,
            port,
            mport,
            3600.0,
            &dir.join(format!("learner{round}.log")),
        )?;
        let rows = list_retry(&learner.url)?;
        match rows.iter().find(|r| r["experiment_id"] == id.as_str()) {
            None => seen.0 += 1,
            Some(r) => {
                assert_eq!(r["state"], "running", "round {round}: {r}");
                seen.1 += 1;
            }
        }
        assert!(
            rows.iter().all(|r| r["state"] == "running"),
            "round {round}: {rows:?}"
        );
        // Creating it again converges.
        assert_eq!(create_experiment(&learner.url, &id, &cfg, 9)?, id);
        status(&learner.url, &id)?;
    }
    println!("after the kill: {} absent, {} complete", seen.0, seen.1);
    let leftovers: Vec<_> = std::fs::read_dir(data.join("experiments"))?
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    learner.proc.kill9();
    Ok(())
}

#[test]
fn generated_ids_never_repeat_across_a_restart() -> anyhow::Result<()> {
    let _g = serial();
    let dir = scratch("ids");
    let cfg = small_config(&dir).display().to_string();
    let data = dir.join("data");
    let (port, mport) = (free_port(), free_port());
    let create = |url: &str, seed: &str| {
        cli(&[
            "experiment",
            "create",
            "--learner",
            url,
            "--config",
            &cfg,
            "--seed",
            seed,
            "--condition",
            "40hz-standard",
        ])
    };
    let mut learner = start_learner(&data, port, mport, 3600.0, &dir.join("l1.log"))?;
    list_retry(&learner.url)?;
    let a = create(&learner.url, "4")?;
    let b = create(&learner.url, "4")?;
    assert_ne!(a, b);
    learner.proc.sigterm();
    assert!(learner.proc.wait(Duration::from_secs(60))?);
    let mut learner = start_learner(&data, port, mport, 3600.0, &dir.join("l2.log"))?;
    list_retry(&learner.url)?;
    // The same spec and another spec: both get ids no experiment had.
    let c = create(&learner.url, "4")?;
    let d = create(&learner.url, "5")?;
    assert!(![&a, &b].contains(&&c), "{c} repeats {a} or {b}");
    assert!(![&a, &b, &c].contains(&&d), "{d}");
    assert_eq!(list(&learner.url)?.len(), 4);
    learner.proc.kill9();
    Ok(())
}

#[test]
fn an_experiment_serves_while_another_still_replays_its_log() -> anyhow::Result<()> {
    let _g = serial();
    let dir = scratch("slow-restore");
    let data = dir.join("data");
    let (port, mport) = (free_port(), free_port());
    let mut learner = start_learner(&data, port, mport, 3600.0, &dir.join("l1.log"))?;
    // `slow` owes many updates per transition on wide critics: replaying its log takes a while.
    let slow_cfg = dir.join("slow.toml");
    std::fs::write(
        &slow_cfg,
        "[sac]\nlearning_starts = 64\nupdates_per_transition = 6.0\nbatch_size = 256\ncritic_hidden = [256, 256]\nreplay_capacity = 100000\n",
    )?;
    create_experiment(&learner.url, "slow", &slow_cfg, 1)?;
    create_experiment(&learner.url, "fast", &small_config(&dir), 2)?;
    let mut w = spawn(
        "worker",
        &worker_args(&learner.url, "slow", 0, 1200, &dir),
        &dir.join("w.log"),
    )?;
    assert!(w.wait(Duration::from_secs(300))?, "the worker finished");
    let before = status(&learner.url, "slow")?;
    learner.proc.kill9();
    let learner = start_learner(&data, port, mport, 3600.0, &dir.join("l2.log"))?;
    let t = Instant::now();
    let fast = status_retry(&learner.url, "fast", Duration::from_secs(60))?;
    let fast_after = t.elapsed();
    let slow_then = status(&learner.url, "slow");
    let slow = status_retry(&learner.url, "slow", Duration::from_secs(300))?;
    let slow_after = t.elapsed();
    println!(
        "fast served after {fast_after:?}, slow after {slow_after:?} ({} updates replayed)",
        u(&slow, "updates")
    );
    assert_eq!(fast["experiment_id"], "fast");
    let e = slow_then
        .expect_err("slow still restoring when fast serves")
        .to_string();
    assert!(e.contains("being restored"), "{e}");
    assert_eq!(
        u(&slow, "transitions_accepted"),
        u(&before, "transitions_accepted")
    );
    assert_eq!(u(&slow, "updates"), u(&before, "updates"));
    drop(learner);
    Ok(())
}
