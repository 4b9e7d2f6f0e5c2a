//! Bounds that hold per learner, not only per request (rows 9 and 10 of the hostile-client probe),
//! against a real learner: a learner-wide bound on experiments, refused up front by `experiment
//! apply` and with RESOURCE_EXHAUSTED by CreateExperiment, reported in /metrics; and a list that
//! stays small whatever the experiments' TOML texts hold.

use std::time::Duration;

use anyhow::Result;
use concerto_integration::*;

/// The experiment list once the learner serves.
fn list_retry(url: &str) -> Result<Vec<serde_json::Value>> {
    let t = std::time::Instant::now();
    loop {
        match cli(&["experiment", "list", "--learner", url, "--json"]) {
            Ok(out) => return Ok(serde_json::from_str(&out)?),
            Err(e) if t.elapsed() > Duration::from_secs(60) => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

fn apply(url: &str, farm: &std::path::Path) -> (bool, String) {
    let out = std::process::Command::new(binary())
        .args(["experiment", "apply", "--learner", url])
        .arg(farm)
        .output()
        .expect("apply runs");
    (
        out.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

#[test]
fn the_number_of_experiments_is_bounded_learner_wide() -> Result<()> {
    let _g = serial();
    let dir = scratch("max-experiments");
    let cfg = small_config(&dir);
    let mut l = start_learner_with(
        &dir.join("data"),
        free_port(),
        free_port(),
        600.0,
        &dir.join("learner.log"),
        &["--max-experiments", "3"],
        &[],
    )?;
    for i in 0..3 {
        create_experiment(&l.url, &format!("e{i}"), &cfg, i)?;
    }
    // CreateExperiment beyond the bound: RESOURCE_EXHAUSTED naming it, nothing on disk.
    let e = cli(&[
        "experiment",
        "create",
        "--learner",
        &l.url,
        "--id",
        "e3",
        "--condition",
        "40hz-standard",
    ])
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("ResourceExhausted")
            || e.contains("RESOURCE_EXHAUSTED")
            || e.contains("resource"),
        "{e}"
    );
    assert!(e.contains("--max-experiments"), "{e}");
    assert!(!dir.join("data/experiments/e3").exists());
    // A farm file beyond the bound is refused before anything is created.
    let farm = dir.join("farm.toml");
    std::fs::write(
        &farm,
        "[[matrix]]\nprefix = \"m\"\nconditions = [\"40hz-standard\"]\nseeds = [0, 1, 2, 3, 4]\n",
    )?;
    let (ok, out) = apply(&l.url, &farm);
    assert!(
        !ok && out.contains("--max-experiments 3") && out.contains("nothing was created"),
        "{out}"
    );
    let listed: Vec<serde_json::Value> = serde_json::from_str(&cli(&[
        "experiment",
        "list",
        "--learner",
        &l.url,
        "--json",
    ])?)?;
    assert_eq!(listed.len(), 3, "{listed:?}");
    // The bound is in /metrics.
    let page = scrape(l.metrics_port)?;
    assert!(
        page.contains("concerto_learner_bound{bound=\"max_experiments\"} 3"),
        "{page}"
    );
    l.proc.kill9();
    Ok(())
}

#[test]
fn a_list_of_experiments_with_large_specs_stays_small() -> Result<()> {
    let _g = serial();
    let dir = scratch("list-size");
    let mut l = start_learner(
        &dir.join("data"),
        free_port(),
        free_port(),
        600.0,
        &dir.join("learner.log"),
    )?;
    // 40 experiments whose config and realism TOML are 60 KB each (comments: within every
    // limit): 4.8 MB of specs, beyond a client's 4 MiB message limit if a list carried them.
    let pad = |mut text: String| {
        while text.len() < 60_000 {
            text.push_str("# padding padding padding padding padding padding padding padding\n");
        }
        text
    };
    let big = dir.join("big.toml");
    std::fs::write(
        &big,
        pad("[sac]\nlearning_starts = 256\nreplay_capacity = 100000\n".into()),
    )?;
    let realism = dir.join("realism.toml");
    std::fs::write(&realism, pad("angle_noise_deg = 0.1\n".into()))?;
    let (big_s, realism_s) = (big.display().to_string(), realism.display().to_string());
    list_retry(&l.url)?;
    for i in 0..40 {
        let id = format!("big{i}");
        cli(&[
            "experiment",
            "create",
            "--learner",
            &l.url,
            "--id",
            &id,
            "--config",
            &big_s,
            "--realism",
            &realism_s,
            "--condition",
            "40hz-standard",
        ])?;
    }
    let out = cli(&["experiment", "list", "--learner", &l.url, "--json"])?;
    let rows: Vec<serde_json::Value> = serde_json::from_str(&out)?;
    assert_eq!(rows.len(), 40);
    assert!(out.len() < 64 * 1024, "the list is {} bytes", out.len());
    // The whole spec is still one GetExperiment away.
    let s = status(&l.url, "big3")?;
    assert!(s["experiment_id"] == "big3", "{s}");
    l.proc.kill9();
    Ok(())
}
