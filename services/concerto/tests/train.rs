//! The embedded training run end to end: outputs, reproducibility from a seed, policy inspection.

use std::process::Command;

fn concerto(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_concerto"))
        .args(args)
        .output()
        .expect("run concerto")
}

fn train(dir: &std::path::Path, extra: &[&str]) -> serde_json::Value {
    let seed = if extra.contains(&"--seed") {
        None
    } else {
        Some("7")
    };
    let mut args = vec!["train", "--steps", "6000", "--out", dir.to_str().unwrap()];
    if !extra.contains(&"--condition") {
        args.extend_from_slice(&["--condition", "20hz-standard"]);
    }
    if let Some(seed) = seed {
        args.extend_from_slice(&["--seed", seed]);
    }
    args.extend_from_slice(extra);
    let out = concerto(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn same_seed_gives_identical_metrics_and_summary_has_every_field() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let s = train(a.path(), &[]);
    train(b.path(), &[]);
    let ma = std::fs::read_to_string(a.path().join("metrics.csv")).unwrap();
    let mb = std::fs::read_to_string(b.path().join("metrics.csv")).unwrap();
    assert_eq!(ma.lines().count(), 7, "header + one row per 1000 steps");
    assert_eq!(ma, mb, "same seed, same metrics.csv");
    for k in [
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
    ] {
        assert!(s.get(k).is_some(), "summary.json lacks {k}");
    }
    assert_eq!(s.as_object().unwrap().len(), 14, "exactly the named fields");
    assert_eq!(s["env_steps"], 6000);
    assert_eq!(
        s["damage_events"], 0,
        "interleaved training never reaches 90°"
    );
    // Issue 3: "about 10° or less" over the first 500 steps with interleaving (pure SAC reaches
    // 90° within them). Those steps come before the first update (learning starts at 256
    // transitions = 512 env steps), so this is the untrained policy in every other slot: 10.5°
    // for seed 7 with the Concerto actor, 9.2° with the MLP; the 1000 Hz PID alone has 4.1°.
    let first500 = s["first500_mean_abs_error_deg"].as_f64().unwrap();
    assert!(first500 <= 11.0, "first-500 mean |E| {first500}°");

    let c = tempfile::tempdir().unwrap();
    train(c.path(), &["--seed", "8"]);
    let mc = std::fs::read_to_string(c.path().join("metrics.csv")).unwrap();
    assert_ne!(ma, mc, "another seed, another run");
}

#[test]
fn policy_log_lists_every_version_with_lineage() {
    let d = tempfile::tempdir().unwrap();
    train(d.path(), &[]);
    let out = concerto(&["policy", "log", d.path().to_str().unwrap(), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let log: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    assert!(log.len() >= 2);
    assert_eq!(log[0]["branch"], "init");
    for (i, l) in log.iter().enumerate() {
        assert_eq!(l["version"], (i + 1) as u64, "versions grow by one");
        if i > 0 {
            assert_eq!(l["parents"][0], i as u64);
        }
    }
    let f = d.path().join("a.safetensors");
    let out = concerto(&[
        "policy",
        "export",
        d.path().to_str().unwrap(),
        "2",
        f.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(std::fs::metadata(&f).unwrap().len() > 1000);
    let out = concerto(&["policy", "show", d.path().to_str().unwrap(), "999999"]);
    assert!(!out.status.success());
}

/// Issue 13: a matrix (`--seeds`, `--conditions`) runs its experiments as group updates in one
/// process and writes one run directory per experiment, each exactly what its solo run writes.
#[test]
fn a_matrix_writes_what_its_solo_runs_write() {
    let m = tempfile::tempdir().unwrap();
    let out = concerto(&[
        "train",
        "--seeds",
        "7,8",
        "--conditions",
        "20hz-standard,40hz-maneuvering",
        "--steps",
        "6000",
        "--threads",
        "1",
        "--json",
        "--out",
        m.path().to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let all: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        all.as_array().unwrap().len(),
        4,
        "one summary per experiment"
    );
    for (condition, seed) in [("20hz-standard", "7"), ("40hz-maneuvering", "8")] {
        let solo = tempfile::tempdir().unwrap();
        let s = train(solo.path(), &["--condition", condition, "--seed", seed]);
        let dir = m.path().join(format!("{condition}-s{seed}"));
        for file in [
            "metrics.csv",
            "terminations.csv",
            "experiment.json",
            "config.json",
        ] {
            assert_eq!(
                std::fs::read_to_string(dir.join(file)).unwrap(),
                std::fs::read_to_string(solo.path().join(file)).unwrap(),
                "{condition} seed {seed}: {file} differs from the solo run's"
            );
        }
        let g: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
        for k in [
            "best_avg_reward",
            "eval_avg_reward",
            "updates",
            "env_steps",
            "damage_events",
        ] {
            assert_eq!(g[k], s[k], "{condition} seed {seed}: {k}");
        }
    }
    // A bad matrix is refused before anything runs.
    let bad = concerto(&[
        "train",
        "--conditions",
        "50hz",
        "--out",
        m.path().join("x").to_str().unwrap(),
    ]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown condition"));
}

/// `policy act DIR VERSION [--average K]` on a fixed set of observations.
fn act(dir: &std::path::Path, version: &str, average: &str, obs: &std::path::Path) -> String {
    let out = concerto(&[
        "policy",
        "act",
        dir.to_str().unwrap(),
        version,
        "--average",
        average,
        "--obs",
        obs.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn a_warm_start_begins_with_the_source_actor_bit_for_bit() {
    let root = tempfile::tempdir().unwrap();
    let src = root.path().join("src");
    train(&src, &[]);
    let obs = root.path().join("obs.csv");
    let rows: Vec<String> = (0..4)
        .map(|r| {
            (0..36)
                .map(|i| format!("{}", ((r * 36 + i) as f32 * 0.37).sin()))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect();
    std::fs::write(&obs, rows.join("\n")).unwrap();
    let from = |spec: &str| format!("{}{spec}", src.display());

    // One version: version 1 of the new run is it.
    let one = root.path().join("one");
    train(&one, &["--from", &from("@5")]);
    assert_eq!(act(&one, "1", "1", &obs), act(&src, "5", "1", &obs));
    assert_ne!(act(&one, "1", "1", &obs), act(&src, "6", "1", &obs));

    // The mean of 4 versions ending at 6: from the store, and from an averaged export.
    let mean = root.path().join("mean");
    train(&mean, &["--from", &from("@6"), "--average", "4"]);
    let averaged = act(&src, "6", "4", &obs);
    assert_eq!(act(&mean, "1", "1", &obs), averaged);
    assert_ne!(averaged, act(&src, "6", "1", &obs));
    let file = root.path().join("mean.safetensors");
    let out = concerto(&[
        "policy",
        "export",
        src.to_str().unwrap(),
        "6",
        file.to_str().unwrap(),
        "--average",
        "4",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let from_file = root.path().join("from-file");
    train(&from_file, &["--from", file.to_str().unwrap()]);
    assert_eq!(act(&from_file, "1", "1", &obs), averaged);

    // The lineage names the source; later versions are trained from it.
    let out = concerto(&["policy", "log", mean.to_str().unwrap(), "--json"]);
    let log: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(log[0]["branch"], "warm_start");
    assert_eq!(
        log[0]["from"],
        serde_json::json!({"source": src.display().to_string(), "version": 6, "average": 4})
    );
    assert!(
        log[1].get("from").is_none(),
        "only version 1 names it: {}",
        log[1]
    );
    let text = concerto(&["policy", "log", mean.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&text.stdout).contains(&format!(
        "starts from {}@6 (mean of 4 versions)",
        src.display()
    )));
    let exp: serde_json::Value =
        serde_json::from_slice(&std::fs::read(mean.join("experiment.json")).unwrap()).unwrap();
    assert_eq!(
        exp["warm_start"]["average"], 4,
        "experiment.json says it too: {exp}"
    );

    // Another network is refused, naming both, and leaves no run directory behind.
    let bad = root.path().join("bad");
    let out = concerto(&[
        "train",
        "--steps",
        "1000",
        "--actor",
        "mlp",
        "--from",
        &from(""),
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("the source has a concerto actor H=32")
            && err.contains("this experiment has a mlp actor"),
        "{err}"
    );
    assert!(!bad.exists(), "nothing written for a refused source");
}
