//! The binary end to end: reproducible baselines, trace round trip, readable errors.

use std::process::Command;

fn concerto(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_concerto"))
        .args(args)
        .output()
        .expect("run concerto")
}

/// `concerto ARGS` that must succeed (its stderr is the failure message).
fn concerto_ok(args: &[&str]) -> std::process::Output {
    let out = concerto(args);
    assert!(
        out.status.success(),
        "concerto {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn baseline_reproduces_the_spec_table_to_three_digits() {
    let out = concerto(&["baseline", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 16);
    // plant-spec §8, in Table 3/4 order per condition: PID 1000, PID 2000, PI 1000, PD 1000.
    let spec = [
        0.0701, 0.0345, 0.0745, 0.0701, 0.2486, 0.1294, 0.2791, 0.2486, 0.2603, 0.1333, 0.2953,
        0.2603, 0.4645, 0.2574, 0.5819, 0.4645,
    ];
    let mut within = 0;
    for (r, want) in rows.iter().zip(spec) {
        let got = r["avg_reward"].as_f64().unwrap();
        assert!((got - want).abs() / want < 0.005, "{r}: want {want}");
        let paper = r["paper"].as_f64().unwrap();
        if (got / paper - 1.0).abs() <= 0.25 {
            within += 1;
        }
    }
    assert!(
        within >= 13,
        "only {within} cells within ±25 % of the paper"
    );
    let avg = |i: usize| rows[i]["avg_reward"].as_f64().unwrap();
    for c in 0..4 {
        assert!(avg(4 * c + 1) < avg(4 * c), "2000 Hz below 1000 Hz");
        assert!(avg(4 * c + 2) >= avg(4 * c + 3), "PI not below PD");
    }
    assert!((0..12).all(|i| avg(12) >= avg(i)), "60 Hz worst");
    assert!(avg(8) > avg(4), "maneuvering above standard at 40 Hz");
}

#[test]
fn trace_rows_parse_back_to_the_printed_floats() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.csv");
    concerto_ok(&[
        "simulate",
        "--condition",
        "20hz-standard",
        "--steps",
        "50",
        "--trace",
        path.to_str().unwrap(),
        "--json",
    ]);
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("step,t,phi1,phi2,phi3,phi4,phi_dot1"));
    let names: Vec<&str> = header.split(',').collect();
    let owner = names.iter().position(|c| *c == "owner").unwrap();
    assert_eq!(names[owner - 1], "reward");
    assert_eq!(names[owner + 1], "meas_phi1");
    assert_eq!(
        names.last(),
        Some(&"obs35"),
        "the default observation: 36 values"
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 51, "rows k = 0..N");
    for row in rows {
        let cols: Vec<&str> = row.split(',').collect();
        assert_eq!(cols.len(), names.len());
        assert!(
            ["classical", "empty"].contains(&cols[owner]),
            "{}",
            cols[owner]
        );
        for (name, c) in names.iter().zip(&cols).skip(1) {
            if name.starts_with("obs") {
                let v: f32 = c.parse().unwrap();
                assert_eq!(format!("{v}"), *c, "round trip of {name}");
            } else if *name != "owner" {
                let v: f64 = c.parse().unwrap();
                assert_eq!(format!("{v}"), *c, "round trip of {name}");
            }
        }
    }
}

#[test]
fn bad_input_is_one_readable_line_and_a_failure() {
    for args in [
        vec![
            "simulate",
            "--condition",
            "custom",
            "--frequency",
            "40",
            "--amplitudes",
            "60,95,60,60",
        ],
        vec![
            "simulate",
            "--condition",
            "custom",
            "--frequency",
            "-3",
            "--amplitudes",
            "60,60,60,60",
        ],
        vec![
            "simulate",
            "--condition",
            "custom",
            "--amplitudes",
            "60,60,60,60",
        ],
        vec!["simulate", "--rate", "1500"],
        vec!["simulate", "--params", "/nonexistent/plant.toml"],
    ] {
        let out = concerto(&args);
        assert!(!out.status.success(), "{args:?} should fail");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.trim().lines().count() == 1 || err.contains("Usage"),
            "{args:?}: {err}"
        );
    }
    let out = concerto(&[
        "simulate",
        "--condition",
        "custom",
        "--frequency",
        "40",
        "--amplitudes",
        "60,95,60,60",
    ]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("amplitudes[2]"));
}

#[test]
fn params_file_typos_are_rejected_with_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("p.toml");
    std::fs::write(&p, "[plant]\nrhoo = 1.0\n").unwrap();
    let out = concerto(&["simulate", "--params", p.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("rhoo"));
    std::fs::write(&p, "[plant]\nrho = nan\n").unwrap();
    let out = concerto(&["simulate", "--params", p.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("rho"));
}

/// `redraw_every_steps`: every worker flies a new draw every N of its env steps (benches.json
/// lists each with the step it starts at), and the run is still one function of its seed.
#[test]
fn workers_redraw_their_benches_on_schedule_reproducibly() {
    let dir = tempfile::tempdir().unwrap();
    let realism = dir.path().join("mix.toml");
    std::fs::write(
        &realism,
        "angle_noise_deg = [0.0, 0.2]\nactuation_delay_steps = [0, 1]\nredraw_every_steps = 2000\n[perturb]\nj_motor = 0.1\n",
    )
    .unwrap();
    let train = |name: &str| {
        let run = dir.path().join(name);
        let out = concerto(&[
            "train",
            "--steps",
            "12000",
            "--workers",
            "2",
            "--realism",
            realism.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        run
    };
    let (a, b) = (train("a"), train("b"));
    let benches: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("benches.json")).unwrap()).unwrap();
    let entries = benches.as_array().unwrap();
    // 6,000 steps per worker: draws from steps 0, 2000 and 4000 (none at the end of the run).
    let mut starts: Vec<(u64, u64)> = entries
        .iter()
        .map(|e| {
            (
                e["worker"].as_u64().unwrap(),
                e["from_step"].as_u64().unwrap(),
            )
        })
        .collect();
    starts.sort();
    assert_eq!(
        starts,
        [(0, 0), (0, 2000), (0, 4000), (1, 0), (1, 2000), (1, 4000)]
    );
    for (i, x) in entries.iter().enumerate() {
        for y in &entries[i + 1..] {
            assert_ne!(x["realism"], y["realism"], "{benches}");
        }
    }
    for f in ["metrics.csv", "benches.json"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs between two runs of one seed"
        );
    }
}

/// `train --workers K --realism` gives each worker its own bench (benches.json), and `policy
/// evaluate` is a pure function of its seed: the same JSON twice, on one core or two.
#[test]
fn randomised_workers_and_a_reproducible_evaluation() {
    let dir = tempfile::tempdir().unwrap();
    let realism = dir.path().join("mix.toml");
    std::fs::write(
        &realism,
        "angle_noise_deg = [0.0, 0.2]\nactuation_delay_steps = [0, 1]\ntorque_limit = 0.5\n[perturb]\nj_motor = 0.1\n",
    )
    .unwrap();
    let run = dir.path().join("run");
    let out = concerto(&[
        "train",
        "--steps",
        "4000",
        "--workers",
        "3",
        "--realism",
        realism.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let benches: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("benches.json")).unwrap()).unwrap();
    let drawn: Vec<&serde_json::Value> = benches
        .as_array()
        .unwrap()
        .iter()
        .map(|b| &b["realism"])
        .collect();
    assert_eq!(drawn.len(), 3);
    assert!(drawn[0] != drawn[1] && drawn[1] != drawn[2], "{benches}");

    let evaluate_with = |seed: &str, threads: &str, extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_concerto"))
            .env("RAYON_NUM_THREADS", threads)
            .args([
                "policy",
                "evaluate",
                run.to_str().unwrap(),
                "--realism",
                realism.to_str().unwrap(),
                "--benches",
                "4",
                "--steps",
                "1500",
                "--seed",
                seed,
                "--json",
            ])
            .args(extra)
            .output()
            .unwrap()
    };
    let evaluate = |seed: &str, threads: &str| {
        let out = evaluate_with(seed, threads, &[]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stdout
    };
    let one = evaluate("5", "1");
    assert_eq!(
        one,
        evaluate("5", "2"),
        "bit-reproducible on any number of cores"
    );
    assert_ne!(one, evaluate("6", "2"), "another seed, other benches");
    let v: serde_json::Value = serde_json::from_slice(&one).unwrap();
    let b = v["benches"].as_array().unwrap();
    assert_eq!(b.len(), 4);
    for bench in b {
        assert!(bench["pid_1000hz"]["avg_reward"].as_f64().unwrap() > 0.0);
        assert!(bench["policy"]["avg_reward"].as_f64().is_some());
        // The true-angle score is the measured one exactly where the bench has no sensor noise.
        for c in ["policy", "pid_1000hz", "pid_2000hz"] {
            let (measured, truth) = (&bench[c]["avg_reward"], &bench[c]["avg_true_cost"]);
            let noiseless = bench["realism"]["angle_noise_deg"].as_f64() == Some(0.0);
            assert_eq!(noiseless, measured == truth, "{c}: {bench}");
        }
    }
    assert_eq!(v["summary"]["benches"], 4);
    assert!(
        v["summary"]["median_true_improvement_pct"]
            .as_f64()
            .is_some()
    );

    // The mean of the last versions' weights: one version is the version itself, two are another
    // actor, and an average that reaches before version 1 is refused with what was wrong.
    let averaged = |n: &str| evaluate_with("5", "2", &["--average", n]);
    assert_eq!(averaged("1").stdout, one);
    let two: serde_json::Value = serde_json::from_slice(&averaged("2").stdout).unwrap();
    let latest = v["summary"]["version"].as_u64().unwrap();
    assert_eq!(two["summary"]["first_version"].as_u64(), Some(latest - 1));
    assert_ne!(two["benches"], v["benches"]);
    for bad in ["0", &(latest + 1).to_string()] {
        let e = averaged(bad);
        assert!(!e.status.success());
        assert!(
            String::from_utf8_lossy(&e.stderr).contains("--average"),
            "{}",
            String::from_utf8_lossy(&e.stderr)
        );
    }

    let e = concerto(&[
        "policy",
        "evaluate",
        run.to_str().unwrap(),
        "--realism",
        dir.path().join("missing.toml").to_str().unwrap(),
    ]);
    assert!(!e.status.success());
    assert!(String::from_utf8_lossy(&e.stderr).contains("missing.toml"));
}

/// On benches where the 1000 Hz PID alone passes 90° (60 Hz with a torque limit and a slot of
/// delay), the evaluation says so instead of silently scoring fewer benches: the bench's PID cost
/// is "damaged", no improvement is stated there, and the summary counts both.
#[test]
fn evaluate_counts_the_benches_the_pid_alone_damages() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run60");
    concerto_ok(&[
        "train",
        "--condition",
        "60hz-standard",
        "--steps",
        "2000",
        "--out",
        run.to_str().unwrap(),
        "--json",
    ]);
    let realism = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/realism/imperfect-bench.toml"
    );
    let args = [
        "policy",
        "evaluate",
        run.to_str().unwrap(),
        "--realism",
        realism,
        "--benches",
        "4",
        "--steps",
        "1500",
        "--seed",
        "1000",
    ];
    let json = concerto_ok(&[&args[..], &["--json"]].concat());
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    let b = v["benches"].as_array().unwrap();
    let damaged = b
        .iter()
        .filter(|x| x["pid_1000hz"]["terminated"].as_bool().unwrap())
        .count() as u64;
    assert!(damaged >= 1, "this draw has PID-damaged benches: {v}");
    let s = &v["summary"];
    assert_eq!(s["pid_1000hz_damage_events"].as_u64(), Some(damaged));
    assert_eq!(s["scored_benches"].as_u64(), Some(4 - damaged));
    assert_eq!(s["damage_events"], 0, "the interleaved loop flies them all");
    assert!(s["worst_improvement_vs_2000hz_pct"].as_f64().is_some());
    let table = concerto_ok(&args);
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(text.contains("damaged"), "{text}");
    assert!(
        text.contains(&format!("the PID alone damaged {damaged}")),
        "{text}"
    );
}

/// `concerto … | head`: a reader that goes away ends the command quietly (the SIGPIPE a Unix
/// tool ends with), not with a panic about a broken pipe.
#[cfg(unix)]
#[test]
fn a_closed_pipe_ends_a_printing_command_quietly() {
    use std::os::unix::process::ExitStatusExt;
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_concerto"))
        .args(["baseline", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run concerto");
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("wait");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("panicked") && !stderr.contains("Broken pipe"),
        "{stderr}"
    );
    assert_eq!(
        out.status.signal(),
        Some(libc::SIGPIPE),
        "{:?}: {stderr}",
        out.status
    );
}
