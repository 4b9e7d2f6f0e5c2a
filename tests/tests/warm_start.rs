//! A learner's experiment started from a simulated run (docs/sim-to-bench.md), against a real
//! learner: `experiment create --from RUN@V --average K` makes version 1 that actor bit for bit
//! (the source and the new experiment's store give the same actions), its lineage names the
//! source, `experiment:ID` takes one of the same learner's experiments, and another network is refused with INVALID_ARGUMENT naming both shapes, nothing
//! created.

use anyhow::Result;
use concerto_integration::*;

#[test]
fn an_experiment_starts_from_a_run_on_the_learners_disk() -> Result<()> {
    let _g = serial();
    let dir = scratch("warm-start");
    let run = dir.join("sim");
    cli(&[
        "train",
        "--condition",
        "40hz-standard",
        "--steps",
        "6000",
        "--out",
        &run.display().to_string(),
    ])?;
    let data = dir.join("data");
    let mut learner = start_learner(
        &data,
        free_port(),
        free_port(),
        600.0,
        &dir.join("learner.log"),
    )?;
    let from = format!("{}@6", run.display());
    let create = |id: &str, extra: &[&str]| {
        let mut a = vec![
            "experiment",
            "create",
            "--learner",
            &learner.url,
            "--id",
            id,
            "--condition",
            "40hz-standard",
            "--from",
            &from,
        ];
        a.extend_from_slice(extra);
        cli_when_up(&a)
    };
    create("warm", &["--average", "3"])?;
    // An experiment of the same learner, read from the store the learner holds open.
    cli(&[
        "experiment",
        "create",
        "--learner",
        &learner.url,
        "--id",
        "warm-again",
        "--condition",
        "40hz-standard",
        "--from",
        "experiment:warm@1",
    ])?;
    let refused =
        create("wrong", &["--actor", "mlp"]).expect_err("an mlp experiment from a concerto run");
    let m = format!("{refused:#}");
    assert!(
        m.contains("InvalidArgument") || m.contains("invalid"),
        "{m}"
    );
    assert!(
        m.contains("the source has a concerto actor H=32")
            && m.contains("this experiment has a mlp actor"),
        "both shapes named: {m}"
    );
    assert!(
        !data.join("experiments/wrong").exists(),
        "nothing created for a refused source"
    );
    learner.proc.kill9();

    let exp = data.join("experiments/warm");
    let obs = dir.join("obs.csv");
    std::fs::write(&obs, format!("{}\n", vec!["0.2"; 36].join(",")))?;
    let act = |d: &std::path::Path, v: &str, k: &str| {
        cli(&[
            "policy",
            "act",
            &d.display().to_string(),
            v,
            "--average",
            k,
            "--obs",
            &obs.display().to_string(),
        ])
    };
    assert_eq!(
        act(&exp, "1", "1")?,
        act(&run, "6", "3")?,
        "version 1 is the mean of versions 4..=6"
    );
    assert_eq!(
        act(&data.join("experiments/warm-again"), "1", "1")?,
        act(&exp, "1", "1")?,
        "experiment:warm@1 on the same learner"
    );
    let log: serde_json::Value = serde_json::from_str(&cli(&[
        "policy",
        "log",
        &exp.display().to_string(),
        "--json",
    ])?)?;
    assert_eq!(log[0]["branch"], "warm_start");
    assert_eq!(
        log[0]["from"],
        serde_json::json!({"source": run.display().to_string(), "version": 6, "average": 3})
    );
    Ok(())
}
