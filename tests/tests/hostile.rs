//! A wrong or hostile client against a real `concerto learner` process. Each test is one numbered
//! expectation of the learner's robustness; every sub-case is checked (and reported) even when an
//! earlier one fails (`raw::Checks`), so one run says everything that is off.
//!
//! 1. `spec_validation_writes_nothing` — CreateExperiment with `gamma = 1.5`, an absurd
//!    `replay_capacity`, a 4 MB unparseable TOML (three times), an unknown preset / controller /
//!    actor / condition: INVALID_ARGUMENT naming the field, no server path in the message, the data
//!    directory's tree unchanged, the learner alive.
//! 2. `restart_with_a_broken_experiment` — `bad`'s checkpoint corrupted, its spec made invalid, its
//!    checkpoint deleted: the learner restarts and serves `good`; `bad` answers FAILED_PRECONDITION;
//!    `concerto_experiments{state="failed"} 1`.
//! 3. `panicking_experiment_thread` — `CONCERTO_FAULT_PANIC_EXPERIMENT=boom`: boom's push fails, boom
//!    is FAILED_PRECONDITION mentioning `panic`, `ok` goes on, the process lives.
//! 4. `undecodable_input` — bytes that are not protobuf, a non-UTF-8 experiment id, a 65 MiB
//!    message, a `count = 0` batch, on PushStream and unary Push.
//! 5. `overlong_ids_are_refused_without_echo` — a 1 MiB experiment id on Register, GetExperiment,
//!    Push and CreateExperiment.
//! 6. `bounded_resources` — 8 concurrent 60 MiB pushes under `--decode-budget-mib 128` (the learner
//!    stays responsive and small), `--idle-timeout-secs 3` (silent TCP and HTTP/2 peers are
//!    dropped), `--max-streams-per-connection 8` (advertised in the HTTP/2 settings).
//! 7. `visibility_and_semantics` — an acknowledged push is visible at once; a missing `avg_reward`
//!    is NaN, not 0; sequence `u64::MAX` works and its resend is a duplicate.
//! 8. `reflection_v1_and_v1alpha` — server reflection lists the services on both protocol versions.
//!
//! Messages are built with hand-written prost mirrors and sent through a raw codec
//! (`tests/src/raw.rs`), so malformed bytes reach the server exactly as written.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use bytes::Bytes;
use concerto_integration::raw::{self, Checks, Frame, Raw, msg};
use concerto_integration::*;
use tokio::runtime::Runtime;
use tonic::{Code, Status, Streaming};

fn runtime() -> Result<Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// Wait until the learner answers health SERVING; an error (with the log's tail) if it exits first
/// or does not get there within `timeout`.
fn await_serving(
    rt: &Runtime,
    l: &mut Learner,
    log: &Path,
    timeout: Duration,
) -> std::result::Result<Raw, String> {
    let t = Instant::now();
    loop {
        if !l.proc.running() {
            return Err(format!(
                "learner exited before serving; its log ends:\n{}",
                raw::log_reason(log)
            ));
        }
        if let Ok(r) = rt.block_on(raw::connect_serving(&l.url, Duration::from_millis(200))) {
            return Ok(r);
        }
        if t.elapsed() > timeout {
            return Err(format!(
                "learner not serving within {timeout:?}; its log ends:\n{}",
                raw::log_reason(log)
            ));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Start a learner with `flags`. Today's learner refuses flags it does not know: that is recorded
/// as a failure, and the learner is started again without them so that the rest of the test still
/// reports how the learner behaves.
fn start_flagged(
    rt: &Runtime,
    c: &mut Checks,
    dir: &Path,
    flags: &[&str],
    env: &[(&str, &str)],
) -> Result<(Learner, Raw)> {
    let data = dir.join("data");
    let log = dir.join("learner.log");
    let mut l = start_learner_with(&data, free_port(), free_port(), 600.0, &log, flags, env)?;
    match await_serving(rt, &mut l, &log, Duration::from_secs(30)) {
        Ok(r) => {
            c.check(true, format!("learner accepts {flags:?}"));
            Ok((l, r))
        }
        Err(e) if !l.proc.running() => {
            c.check(false, format!("learner refuses {flags:?}: {e}"));
            eprintln!("restarting the learner without {flags:?} to observe the rest");
            let log = dir.join("learner-noflags.log");
            let mut l = start_learner_with(&data, free_port(), free_port(), 600.0, &log, &[], env)?;
            let r = await_serving(rt, &mut l, &log, Duration::from_secs(30))
                .map_err(anyhow::Error::msg)?;
            Ok((l, r))
        }
        Err(e) => bail!(e),
    }
}

/// What the next message of a push stream was.
enum Next {
    Ack(msg::PushAck),
    /// The stream ended with status OK.
    End,
    Status(Status),
    Timeout,
}

impl std::fmt::Display for Next {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Next::Ack(a) => write!(
                f,
                "ack of sequence {} (accepted {}, duplicate {})",
                a.sequence, a.accepted, a.duplicate
            ),
            Next::End => write!(f, "end of stream with status OK"),
            Next::Status(s) => write!(f, "status {}", raw::show(s)),
            Next::Timeout => write!(f, "nothing (stream still open)"),
        }
    }
}

async fn next(s: &mut Streaming<Bytes>, timeout: Duration) -> Next {
    match tokio::time::timeout(timeout, s.message()).await {
        Err(_) => Next::Timeout,
        Ok(Ok(None)) => Next::End,
        Ok(Err(st)) => Next::Status(st),
        Ok(Ok(Some(b))) => match raw::ack(b) {
            Ok(a) => Next::Ack(a),
            Err(st) => Next::Status(st),
        },
    }
}

fn next_is(n: &Next, code: Code) -> bool {
    matches!(n, Next::Status(s) if s.code() == code)
}

fn obs_dim(rt: &Runtime, r: &Raw, id: &str) -> Result<usize> {
    let reg = rt
        .block_on(r.register(id, 1))
        .map_err(|s| anyhow::anyhow!("register {id}: {}", raw::show(&s)))?;
    Ok(reg.obs_dim as usize)
}

/// The data directory's tree, without the sled files of experiments that exist (sled may rewrite
/// its own files at any time; what matters is what a refused call adds).
fn data_tree(data: &Path) -> std::collections::BTreeSet<String> {
    raw::tree(data)
        .into_iter()
        .filter(|p| !p.contains("/policies/"))
        .collect()
}

fn tree_diff(
    before: &std::collections::BTreeSet<String>,
    after: &std::collections::BTreeSet<String>,
) -> String {
    let added: Vec<_> = after.difference(before).take(8).collect();
    let removed: Vec<_> = before.difference(after).take(8).collect();
    format!("added {added:?}, removed {removed:?}")
}

/// A learner on a fresh data directory `DIR/dataN` with the experiment `other`.
struct Site {
    learner: Learner,
    raw: Raw,
    data: PathBuf,
    log: PathBuf,
}

fn fresh_site(rt: &Runtime, dir: &Path, n: usize) -> Result<Site> {
    let data = dir.join(format!("data{n}"));
    let log = dir.join(format!("learner{n}.log"));
    let mut learner = start_learner(&data, free_port(), free_port(), 600.0, &log)?;
    let raw = await_serving(rt, &mut learner, &log, Duration::from_secs(30))
        .map_err(anyhow::Error::msg)?;
    rt.block_on(raw.create("other", raw::spec(raw::SMALL_TOML)))
        .map_err(|s| anyhow::anyhow!("create other: {}", raw::show(&s)))?;
    Ok(Site {
        learner,
        raw,
        data,
        log,
    })
}

#[test]
fn spec_validation_writes_nothing() -> Result<()> {
    let _g = serial();
    let dir = scratch("hostile-spec");
    let rt = runtime()?;
    let mut sites = 0;
    let mut site = fresh_site(&rt, &dir, sites)?;
    let mut c = Checks::new("1 spec validation");
    let forbidden = [dir.display().to_string(), "/tmp".to_string()];

    let big_toml = format!("[sac]\ngamma = {}\n", "x".repeat(4_000_000));
    let with = |f: &dyn Fn(&mut msg::ExperimentSpec)| {
        let mut s = raw::spec(raw::SMALL_TOML);
        f(&mut s);
        s
    };
    let cases: Vec<(&str, msg::ExperimentSpec, &str, usize)> = vec![
        ("gamma = 1.5", raw::spec("[sac]\ngamma = 1.5\n"), "gamma", 1),
        (
            "replay_capacity = 10^13",
            raw::spec("[sac]\nreplay_capacity = 10000000000000\n"),
            "replay_capacity",
            1,
        ),
        ("4 MB unparseable TOML", raw::spec(&big_toml), "", 3),
        (
            "unknown preset",
            with(&|s| s.preset = "no-such-preset".into()),
            "preset",
            1,
        ),
        (
            "unknown controller",
            with(&|s| s.controller = "no-such-controller".into()),
            "controller",
            1,
        ),
        (
            "unknown actor",
            with(&|s| s.actor = "no-such-actor".into()),
            "actor",
            1,
        ),
        (
            "unknown condition",
            with(&|s| s.condition = "no-such-condition".into()),
            "condition",
            1,
        ),
    ];
    for (i, (what, spec, field, times)) in cases.into_iter().enumerate() {
        for k in 0..times {
            let what = if times > 1 {
                format!("{what} (#{})", k + 1)
            } else {
                what.to_string()
            };
            let before = data_tree(&site.data);
            let res = rt.block_on(site.raw.create(&format!("refused{i}"), spec.clone()));
            let after = data_tree(&site.data);
            c.check(
                raw::is_code(&res, Code::InvalidArgument),
                format!("{what}: INVALID_ARGUMENT; got {}", raw::outcome(&res)),
            );
            if let Err(s) = &res {
                let m = s.message();
                if !field.is_empty() {
                    c.check(
                        m.contains(field),
                        format!("{what}: the message names `{field}`: {}", raw::show(s)),
                    );
                }
                c.check(
                    !forbidden.iter().any(|p| m.contains(p.as_str())),
                    format!("{what}: no server path in the message: {}", raw::show(s)),
                );
                if times > 1 {
                    c.check(
                        m.len() < 1024,
                        format!("{what}: message < 1 KiB, got {} bytes", m.len()),
                    );
                }
            }
            c.check(
                before == after,
                format!(
                    "{what}: data tree unchanged: {}",
                    tree_diff(&before, &after)
                ),
            );
        }
        // A learner that aborts may take a moment to exit (it prints a backtrace): when `other`
        // does not answer, wait for the process to go before calling it alive.
        let other = rt.block_on(site.raw.get_experiment("other"));
        let alive =
            other.is_ok() || !wait_until(Duration::from_secs(10), || !site.learner.proc.running());
        c.check(alive, format!("learner alive after {what}"));
        if !alive {
            eprintln!(
                "learner died; its log ends:\n{}\nstarting a fresh one for the remaining cases",
                raw::log_reason(&site.log)
            );
            sites += 1;
            site = fresh_site(&rt, &dir, sites)?;
            continue;
        }
        c.check(
            other.is_ok(),
            format!(
                "GetExperiment(other) after {what}: {}",
                raw::outcome(&other)
            ),
        );
    }
    let junk: Vec<_> = (0..=sites)
        .flat_map(|n| {
            let data = dir.join(format!("data{n}"));
            raw::tree(&data)
                .into_iter()
                .filter(|p| p.starts_with("tmp/") || p.starts_with("experiments/refused"))
                .map(move |p| format!("data{n}/{p}"))
        })
        .filter(|p| !p.contains("/policies/"))
        .take(8)
        .collect();
    c.check(
        junk.is_empty(),
        format!("nothing left under tmp/ or experiments/refused*: {junk:?}"),
    );
    c.finish();
    Ok(())
}

#[derive(Debug, Clone, Copy)]
enum Break {
    CorruptCheckpoint,
    InvalidSpec,
    DeleteCheckpoint,
}

/// Regular files under an experiment directory whose path (relative to it) mentions `checkpoint`.
fn checkpoint_files(exp: &Path) -> Vec<PathBuf> {
    raw::files(exp)
        .into_iter()
        .filter(|p| {
            p.strip_prefix(exp)
                .map(|r| r.display().to_string().contains("checkpoint"))
                .unwrap_or(false)
        })
        .collect()
}

fn break_experiment(exp: &Path, how: Break) -> Result<String> {
    match how {
        Break::CorruptCheckpoint => {
            let fs = checkpoint_files(exp);
            for f in &fs {
                let mut b = std::fs::read(f)?;
                let mid = b.len() / 2;
                let end = (mid + 64).min(b.len());
                for x in &mut b[mid..end] {
                    *x ^= 0xff;
                }
                std::fs::write(f, b)?;
            }
            Ok(format!("flipped 64 bytes in the middle of {fs:?}"))
        }
        Break::DeleteCheckpoint => {
            let fs = checkpoint_files(exp);
            for f in &fs {
                std::fs::remove_file(f)?;
            }
            Ok(format!("deleted {fs:?}"))
        }
        Break::InvalidSpec => {
            let p = exp.join("experiment.json");
            let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p)?)?;
            fn set_config(v: &mut serde_json::Value) -> Option<String> {
                match v {
                    serde_json::Value::Object(m) => {
                        for (k, x) in m.iter_mut() {
                            let lk = k.to_lowercase();
                            if x.is_string() && (lk.contains("toml") || lk.contains("config")) {
                                *x = "[sac]\ngamma = 1.5\n".into();
                                return Some(k.clone());
                            }
                        }
                        m.values_mut().find_map(set_config)
                    }
                    serde_json::Value::Array(a) => a.iter_mut().find_map(set_config),
                    _ => None,
                }
            }
            let what = match set_config(&mut v) {
                Some(k) => format!("experiment.json `{k}` = \"[sac]\\ngamma = 1.5\""),
                None => {
                    v = serde_json::json!({"condition": "no-such-condition"});
                    "experiment.json = {\"condition\":\"no-such-condition\"}".into()
                }
            };
            std::fs::write(&p, serde_json::to_vec_pretty(&v)?)?;
            let toml = exp.join("config.toml");
            if toml.exists() {
                std::fs::write(&toml, "[sac]\ngamma = 1.5\n")?;
            }
            Ok(what)
        }
    }
}

fn cp_a(from: &Path, to: &Path) -> Result<()> {
    let _ = std::fs::remove_dir_all(to);
    let st = Command::new("cp").arg("-a").arg(from).arg(to).status()?;
    anyhow::ensure!(st.success(), "cp -a {} {}", from.display(), to.display());
    Ok(())
}

#[test]
fn restart_with_a_broken_experiment() -> Result<()> {
    let _g = serial();
    let dir = scratch("hostile-restart");
    let data = dir.join("data");
    let cfg = small_config(&dir);
    let log = dir.join("learner.log");
    let rt = runtime()?;
    let mut learner = start_learner(&data, free_port(), free_port(), 600.0, &log)?;
    for id in ["good", "bad"] {
        create_experiment(&learner.url, id, &cfg, 1)?;
    }
    let r = await_serving(&rt, &mut learner, &log, Duration::from_secs(30))
        .map_err(anyhow::Error::msg)?;
    let od = obs_dim(&rt, &r, "good")?;
    for id in ["good", "bad"] {
        let a = rt
            .block_on(r.push(&raw::batch(id, 1, 1, 100, od, Some(0.2))))
            .map_err(|s| anyhow::anyhow!("push to {id}: {}", raw::show(&s)))?;
        anyhow::ensure!(a.accepted == 100, "push to {id}: {a:?}");
    }
    drop(r);
    learner.proc.sigterm();
    anyhow::ensure!(
        learner.proc.wait(Duration::from_secs(60))?,
        "learner did not exit cleanly on SIGTERM"
    );
    let bad_dir = data.join("experiments").join("bad");
    let cks = checkpoint_files(&bad_dir);
    anyhow::ensure!(
        !cks.is_empty(),
        "no checkpoint file under {} after SIGTERM: {:?}",
        bad_dir.display(),
        raw::tree(&bad_dir)
    );
    let pristine = dir.join("pristine");
    cp_a(&data, &pristine)?;

    let mut c = Checks::new("2 restart with a broken experiment");
    for how in [
        Break::CorruptCheckpoint,
        Break::InvalidSpec,
        Break::DeleteCheckpoint,
    ] {
        let case = dir.join(format!("{how:?}"));
        cp_a(&pristine, &case)?;
        let what = break_experiment(&case.join("experiments").join("bad"), how)?;
        eprintln!("{how:?}: {what}");
        let log = dir.join(format!("learner-{how:?}.log"));
        let mut l = start_learner(&case, free_port(), free_port(), 600.0, &log)?;
        let r = match await_serving(&rt, &mut l, &log, Duration::from_secs(60)) {
            Ok(r) => r,
            Err(e) => {
                c.check(
                    false,
                    format!("{how:?}: the learner comes up and serves: {e}"),
                );
                continue;
            }
        };
        c.check(true, format!("{how:?}: the learner comes up and serves"));
        let g = rt.block_on(r.get_experiment("good"));
        c.check(
            g.is_ok(),
            format!("{how:?}: GetExperiment(good): {}", raw::outcome(&g)),
        );
        let p = rt.block_on(r.push(&raw::batch("good", 1, 2, 50, od, Some(0.2))));
        c.check(
            matches!(&p, Ok(a) if a.accepted == 50),
            format!(
                "{how:?}: good accepts a push of 50: {}",
                match &p {
                    Ok(a) => format!("accepted {} duplicate {}", a.accepted, a.duplicate),
                    Err(s) => raw::show(s),
                }
            ),
        );
        let calls: [(&str, Result<(), Status>); 3] = [
            (
                "GetExperiment(bad)",
                rt.block_on(r.get_experiment("bad")).map(|_| ()),
            ),
            (
                "Register(bad)",
                rt.block_on(r.register("bad", 1)).map(|_| ()),
            ),
            (
                "Push(bad)",
                rt.block_on(r.push(&raw::batch("bad", 1, 2, 50, od, Some(0.2))))
                    .map(|_| ()),
            ),
        ];
        for (name, res) in calls {
            c.check(
                matches!(&res, Err(s) if s.code() == Code::FailedPrecondition && s.message().len() > 8),
                format!(
                    "{how:?}: {name}: FAILED_PRECONDITION with a reason; got {}",
                    raw::outcome(&res)
                ),
            );
        }
        // A file that is not what was written is damage; a spec that no longer validates fails.
        let state = match how {
            Break::InvalidSpec => "failed",
            _ => "damaged",
        };
        let page = scrape(l.metrics_port).unwrap_or_default();
        let n = raw::sample(&page, &format!("concerto_experiments{{state=\"{state}\"}}"));
        c.check(
            n == Some(1.0),
            format!("{how:?}: metrics `concerto_experiments{{state=\"{state}\"}} 1`; got {n:?}"),
        );
        l.proc.kill9();
    }
    c.finish();
    Ok(())
}

#[test]
fn panicking_experiment_thread() -> Result<()> {
    let _g = serial();
    let dir = scratch("hostile-panic");
    let rt = runtime()?;
    let mut c = Checks::new("3 panicking experiment thread");
    let log = dir.join("learner.log");
    let mut l = start_learner_with(
        &dir.join("data"),
        free_port(),
        free_port(),
        600.0,
        &log,
        &[],
        &[("CONCERTO_FAULT_PANIC_EXPERIMENT", "boom")],
    )?;
    let r =
        await_serving(&rt, &mut l, &log, Duration::from_secs(30)).map_err(anyhow::Error::msg)?;
    for id in ["boom", "ok"] {
        rt.block_on(r.create(id, raw::spec(raw::SMALL_TOML)))
            .map_err(|s| anyhow::anyhow!("create {id}: {}", raw::show(&s)))?;
    }
    let od = obs_dim(&rt, &r, "ok")?;
    let p = rt.block_on(r.push(&raw::batch("boom", 1, 1, 10, od, Some(0.1))));
    c.check(
        p.is_err(),
        format!(
            "push to boom fails; got {} (the learner reads CONCERTO_FAULT_PANIC_EXPERIMENT only when built with --features concerto/fault-injection, as tests/run.sh builds it)",
            raw::outcome(&p)
        ),
    );
    // The experiment is marked failed once the panic is caught; allow the thread a moment.
    let mut last = String::new();
    let failed = wait_until(Duration::from_secs(5), || {
        let g = rt.block_on(r.get_experiment("boom"));
        last = raw::outcome(&g);
        matches!(&g, Err(s) if s.code() == Code::FailedPrecondition && s.message().contains("panic"))
    });
    c.check(
        failed,
        format!("GetExperiment(boom): FAILED_PRECONDITION mentioning `panic`; got {last}"),
    );
    for seq in 1..=2 {
        let p = rt.block_on(r.push(&raw::batch("ok", 1, seq, 10, od, Some(0.1))));
        c.check(
            matches!(&p, Ok(a) if a.accepted == 10),
            format!("ok accepts push {seq}: {}", raw::outcome(&p)),
        );
    }
    c.check(l.proc.running(), "the learner process is alive");
    let mut got = None;
    let seen = wait_until(Duration::from_secs(5), || {
        got = raw::sample(
            &scrape(l.metrics_port).unwrap_or_default(),
            "concerto_experiments{state=\"failed\"}",
        );
        got == Some(1.0)
    });
    c.check(
        seen,
        format!("metrics `concerto_experiments{{state=\"failed\"}} 1`; got {got:?}"),
    );
    c.finish();
    Ok(())
}

#[test]
fn undecodable_input() -> Result<()> {
    let _g = serial();
    let dir = scratch("hostile-undecodable");
    let rt = runtime()?;
    let mut c = Checks::new("4 undecodable input");
    let log = dir.join("learner.log");
    let mut l = start_learner(&dir.join("data"), free_port(), free_port(), 600.0, &log)?;
    let r =
        await_serving(&rt, &mut l, &log, Duration::from_secs(30)).map_err(anyhow::Error::msg)?;
    let id = "undec";
    rt.block_on(r.create(id, raw::spec(raw::SMALL_TOML)))
        .map_err(|s| anyhow::anyhow!("create: {}", raw::show(&s)))?;
    let od = obs_dim(&rt, &r, id)?;
    let t = Duration::from_secs(15);
    let good = |seq: u64| {
        Frame::from(prost::Message::encode_to_vec(&raw::batch(
            id,
            1,
            seq,
            4,
            od,
            Some(0.1),
        )))
    };

    rt.block_on(async {
        // (a) and (b): a good batch, then a bad one, on one stream.
        for (case, seq, bad) in [
            ("(a) not protobuf", 1, Frame::from(raw::garbage())),
            (
                "(b) non-UTF-8 experiment_id",
                2,
                Frame::from(raw::non_utf8_id_batch(1, 3, od)),
            ),
        ] {
            let (tx, mut s) = match r.open_stream(raw::PUSH_STREAM).await {
                Ok(x) => x,
                Err(e) => {
                    c.check(false, format!("{case}: open PushStream: {}", raw::show(&e)));
                    continue;
                }
            };
            let _ = tx.send(good(seq)).await;
            let first = next(&mut s, t).await;
            c.check(
                matches!(&first, Next::Ack(a) if a.sequence == seq && a.accepted == 4),
                format!("{case}: stream acks the good batch {seq} first; got {first}"),
            );
            let _ = tx.send(bad).await;
            let then = next(&mut s, t).await;
            c.check(
                next_is(&then, Code::InvalidArgument),
                format!("{case}: then the stream ends with INVALID_ARGUMENT; got {then}"),
            );
        }
        let p = r.push_bytes(raw::non_utf8_id_batch(1, 4, od)).await;
        c.check(
            raw::is_code(&p, Code::InvalidArgument),
            format!(
                "(b) unary Push with a non-UTF-8 experiment_id: INVALID_ARGUMENT; got {}",
                raw::outcome(&p)
            ),
        );

        // (c) a 65 MiB message, over the 64 MiB limit.
        let big = raw::oversized_batch(id, 65 << 20);
        let slow = Raw::connect_with(&l.url, Duration::from_secs(60)).await;
        match slow {
            Err(e) => {
                c.check(false, format!("(c) connect: {e:#}"));
            }
            Ok(slow) => {
                let p = slow.push_bytes(big.clone()).await;
                c.check(
                    raw::is_code(&p, Code::ResourceExhausted),
                    format!(
                        "(c) unary Push of 65 MiB: RESOURCE_EXHAUSTED; got {}",
                        raw::outcome(&p)
                    ),
                );
                match slow.open_stream(raw::PUSH_STREAM).await {
                    Err(e) => {
                        c.check(
                            e.code() == Code::ResourceExhausted,
                            format!(
                                "(c) PushStream of 65 MiB: RESOURCE_EXHAUSTED; got {}",
                                raw::show(&e)
                            ),
                        );
                    }
                    Ok((tx, mut s)) => {
                        let _ = tx.send(big).await;
                        let n = next(&mut s, Duration::from_secs(30)).await;
                        c.check(
                            next_is(&n, Code::ResourceExhausted),
                            format!("(c) PushStream of 65 MiB: RESOURCE_EXHAUSTED; got {n}"),
                        );
                    }
                }
            }
        }
        let e = concerto_client::ClientError::Rpc {
            op: "push",
            code: Code::ResourceExhausted,
            message: "message too large".into(),
        };
        c.check(
            e.is_permanent(),
            "(c) concerto-client: RESOURCE_EXHAUSTED is permanent (ClientError::is_permanent)",
        );

        // (d) count = 0 with empty arrays.
        let before = r.get_experiment(id).await.map(|s| s.transitions_accepted);
        let p = r.push(&raw::batch(id, 1, 20, 0, od, Some(0.1))).await;
        c.check(
            raw::is_code(&p, Code::InvalidArgument),
            format!("(d) count = 0: INVALID_ARGUMENT; got {}", raw::outcome(&p)),
        );
        let after = r.get_experiment(id).await.map(|s| s.transitions_accepted);
        c.check(
            matches!((&before, &after), (Ok(b), Ok(a)) if a == b),
            format!(
                "(d) transitions_accepted unchanged: before {:?}, after {:?}",
                before.as_ref().map_err(raw::show),
                after.as_ref().map_err(raw::show)
            ),
        );
    });
    c.check(l.proc.running(), "the learner process is alive");
    c.finish();
    Ok(())
}

#[test]
fn overlong_ids_are_refused_without_echo() -> Result<()> {
    let _g = serial();
    let dir = scratch("hostile-longid");
    let rt = runtime()?;
    let mut c = Checks::new("5 overlong ids");
    let log = dir.join("learner.log");
    let mut l = start_learner(&dir.join("data"), free_port(), free_port(), 600.0, &log)?;
    let r =
        await_serving(&rt, &mut l, &log, Duration::from_secs(30)).map_err(anyhow::Error::msg)?;
    let long = "a".repeat(1 << 20);
    let echo = "a".repeat(1000);
    let results: Vec<(&str, Result<(), Status>)> = rt.block_on(async {
        vec![
            ("Register", r.register(&long, 1).await.map(|_| ())),
            ("GetExperiment", r.get_experiment(&long).await.map(|_| ())),
            (
                "Push",
                r.push(&raw::batch(&long, 1, 1, 1, 36, Some(0.1)))
                    .await
                    .map(|_| ()),
            ),
            (
                "CreateExperiment",
                r.create(&long, raw::spec(raw::SMALL_TOML))
                    .await
                    .map(|_| ()),
            ),
        ]
    });
    for (name, res) in results {
        c.check(
            raw::is_code(&res, Code::InvalidArgument),
            format!(
                "{name} with a 1 MiB id: INVALID_ARGUMENT; got {}",
                raw::outcome(&res)
            ),
        );
        if let Err(s) = &res {
            c.check(
                s.message().len() < 1024 && !s.message().contains(&echo),
                format!(
                    "{name}: message < 1 KiB and no echo of the id; got {} bytes",
                    s.message().len()
                ),
            );
        }
    }
    c.check(l.proc.running(), "the learner process is alive");
    let junk: Vec<_> = raw::tree(&dir.join("data"))
        .into_iter()
        .filter(|p| p.contains("aaaa"))
        .take(3)
        .collect();
    c.check(
        junk.is_empty(),
        format!("nothing written for the long id: {junk:?}"),
    );
    c.finish();
    Ok(())
}

/// 6(a): 8 clients push one ~60 MiB batch each at once under `--decode-budget-mib 128`.
fn big_pushes(rt: &Runtime, c: &mut Checks, dir: &Path) -> Result<()> {
    let (mut l, r) = start_flagged(rt, c, dir, &["--decode-budget-mib", "128"], &[])?;
    let id = "big";
    rt.block_on(r.create(
        id,
        raw::spec("[sac]\nreplay_capacity = 250000\nupdates_per_transition = 0.0\n"),
    ))
    .map_err(|s| anyhow::anyhow!("create: {}", raw::show(&s)))?;
    let od = obs_dim(rt, &r, id)?;
    let count = (60usize << 20) / (4 * (2 * od + 4 + 1) + 1);
    let zeros = Bytes::from(vec![0u8; count * od * 4]);
    let url = l.url.clone();
    let deadline = Duration::from_secs(120);
    let (results, polls) = rt.block_on(async {
        let t0 = Instant::now();
        let mut tasks = Vec::new();
        for w in 1..=8u32 {
            let frame = raw::zero_batch_frame(id, w, 1, count, od, &zeros);
            let url = url.clone();
            tasks.push(tokio::spawn(async move {
                let t = Instant::now();
                let res = match Raw::connect_with(&url, deadline).await {
                    Ok(c) => c.push_bytes(frame).await.map(|a| a.accepted),
                    Err(e) => Err(Status::unknown(format!("test client: connect: {e:#}"))),
                };
                (w, res, t.elapsed())
            }));
        }
        let poller = Raw::connect(&url).await;
        let mut polls: Vec<(Duration, String)> = Vec::new();
        while !tasks.iter().all(|t| t.is_finished()) && t0.elapsed() < deadline {
            let t = Instant::now();
            let res = match &poller {
                Ok(p) => {
                    match tokio::time::timeout(Duration::from_secs(10), p.get_experiment(id)).await
                    {
                        Ok(r) => raw::outcome(&r),
                        Err(_) => "no answer within 10 s".into(),
                    }
                }
                Err(e) => format!("poller cannot connect: {e:#}"),
            };
            polls.push((t.elapsed(), res));
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
        let mut results = Vec::new();
        for t in tasks {
            let left = deadline.saturating_sub(t0.elapsed());
            match tokio::time::timeout(left, t).await {
                Ok(Ok(x)) => results.push(x),
                Ok(Err(e)) => {
                    results.push((0, Err(Status::unknown(format!("task: {e}"))), t0.elapsed()))
                }
                Err(_) => results.push((
                    0,
                    Err(Status::deadline_exceeded("test: push hung past 120 s")),
                    t0.elapsed(),
                )),
            }
        }
        (results, polls)
    });
    let pid = l.proc.child.id();
    let hwm = raw::peak_rss(pid);
    for (w, res, took) in &results {
        let fine = match res {
            Ok(_) => true,
            Err(s) => matches!(s.code(), Code::ResourceExhausted | Code::Unavailable),
        };
        c.check(
            fine,
            format!(
                "(a) push of {count} transitions (~60 MiB) by worker {w}: OK, RESOURCE_EXHAUSTED or UNAVAILABLE within 120 s; got {} after {took:.1?}",
                match res {
                    Ok(n) => format!("OK (accepted {n})"),
                    Err(s) => raw::show(s),
                }
            ),
        );
    }
    let slow: Vec<_> = polls
        .iter()
        .filter(|(d, res)| *d > Duration::from_secs(10) || res != "OK")
        .take(5)
        .collect();
    let worst = polls.iter().map(|(d, _)| *d).max().unwrap_or_default();
    c.check(
        slow.is_empty() && !polls.is_empty(),
        format!(
            "(a) a 9th client's GetExperiment answers OK within 10 s during the pushes ({} polls, slowest {worst:.2?}); bad ones: {slow:?}",
            polls.len()
        ),
    );
    match hwm {
        Ok(b) => {
            c.check(
                b < 3 << 29,
                format!(
                    "(a) learner peak RSS (VmHWM) < 1.5 GiB; got {} MiB",
                    b >> 20
                ),
            );
        }
        Err(e) => {
            c.check(false, format!("(a) read VmHWM: {e:#}"));
        }
    }
    c.check(l.proc.running(), "(a) the learner process is alive");
    l.proc.kill9();
    // The write-ahead log of these pushes is hundreds of MiB: do not keep it.
    let _ = std::fs::remove_dir_all(dir.join("data"));
    Ok(())
}

/// 6(b): silent peers are dropped under `--idle-timeout-secs 3`.
fn idle_peers(rt: &Runtime, c: &mut Checks, dir: &Path) -> Result<()> {
    let (l, r) = start_flagged(rt, c, dir, &["--idle-timeout-secs", "3"], &[])?;
    rt.block_on(r.create("idle", raw::spec(raw::SMALL_TOML)))
        .map_err(|s| anyhow::anyhow!("create: {}", raw::show(&s)))?;
    let limit = Duration::from_secs(12);
    let port = l.port;
    let tcp = std::thread::spawn(move || -> Result<(Option<Duration>, usize)> {
        use std::io::Read;
        let mut s = std::net::TcpStream::connect(("127.0.0.1", port))?;
        s.set_read_timeout(Some(Duration::from_millis(250)))?;
        let t = Instant::now();
        let mut got = 0;
        let mut buf = [0u8; 4096];
        while t.elapsed() < limit {
            match s.read(&mut buf) {
                Ok(0) => return Ok((Some(t.elapsed()), got)),
                Ok(n) => got += n,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => return Ok((Some(t.elapsed()), got)),
            }
        }
        Ok((None, got))
    });
    let stream = rt.block_on(async {
        let client = Raw::connect_with(&l.url, Duration::from_secs(60)).await?;
        let t = Instant::now();
        let (tx, mut s) = match client.open_stream(raw::PUSH_STREAM).await {
            Ok(x) => x,
            Err(e) => {
                return Ok::<_, anyhow::Error>((format!("open: {}", raw::show(&e)), t.elapsed()));
            }
        };
        let n = next(&mut s, limit).await;
        drop(tx);
        Ok((n.to_string(), t.elapsed()))
    });
    match tcp
        .join()
        .map_err(|_| anyhow::anyhow!("tcp thread panicked"))?
    {
        Ok((closed, got)) => {
            c.check(
                closed.is_some(),
                format!(
                    "(b) a TCP connection that never sends a byte is closed within {limit:?}; {} (read {got} bytes from the server)",
                    match closed {
                        Some(d) => format!("closed after {d:.1?}"),
                        None => "still open".into(),
                    }
                ),
            );
        }
        Err(e) => {
            c.check(false, format!("(b) raw TCP: {e:#}"));
        }
    }
    match stream {
        Ok((what, took)) => {
            c.check(
                !what.starts_with("nothing"),
                format!(
                    "(b) a silent PushStream is ended within {limit:?}; got {what} after {took:.1?}"
                ),
            );
        }
        Err(e) => {
            c.check(false, format!("(b) PushStream: {e:#}"));
        }
    }
    Ok(())
}

/// 6(c): `--max-streams-per-connection 8` is the HTTP/2 MAX_CONCURRENT_STREAMS setting.
fn max_streams(rt: &Runtime, c: &mut Checks, dir: &Path) -> Result<()> {
    let (l, _r) = start_flagged(rt, c, dir, &["--max-streams-per-connection", "8"], &[])?;
    let port = l.port;
    let seen = rt.block_on(async move {
        let tcp = tokio::net::TcpStream::connect(("127.0.0.1", port)).await?;
        let (send, conn) = h2::client::handshake(tcp).await?;
        tokio::spawn(async move {
            let _ = conn.await;
        });
        let mut send = send.ready().await?;
        let req = tonic::codegen::http::Request::builder()
            .method("POST")
            .uri(format!(
                "http://127.0.0.1:{port}/grpc.health.v1.Health/Check"
            ))
            .header("content-type", "application/grpc")
            .header("te", "trailers")
            .body(())?;
        let (resp, mut body) = send.send_request(req, false)?;
        // An empty HealthCheckRequest: uncompressed, length 0.
        body.send_data(Bytes::from_static(&[0, 0, 0, 0, 0]), true)?;
        let resp = tokio::time::timeout(Duration::from_secs(10), resp).await??;
        anyhow::ensure!(
            resp.status() == 200,
            "health over h2: HTTP {}",
            resp.status()
        );
        Ok::<_, anyhow::Error>(send.current_max_send_streams())
    });
    match seen {
        Ok(n) => {
            c.check(
                n == 8,
                format!("(c) the server's MAX_CONCURRENT_STREAMS is 8; the h2 client sees {n}"),
            );
        }
        Err(e) => {
            c.check(false, format!("(c) h2 handshake: {e:#}"));
        }
    }
    Ok(())
}

/// One sub-case of `bounded_resources`, in its own scratch directory.
type SubCase = fn(&Runtime, &mut Checks, &Path) -> Result<()>;

#[test]
fn bounded_resources() -> Result<()> {
    let _g = serial();
    let rt = runtime()?;
    let mut c = Checks::new("6 bounded resources");
    let sub: [(&str, SubCase); 3] = [
        ("hostile-budget", big_pushes),
        ("hostile-idle", idle_peers),
        ("hostile-streams", max_streams),
    ];
    for (name, f) in sub {
        let dir = scratch(name);
        if let Err(e) = f(&rt, &mut c, &dir) {
            c.check(false, format!("{name}: {e:#}"));
        }
    }
    c.finish();
    Ok(())
}

#[test]
fn visibility_and_semantics() -> Result<()> {
    let _g = serial();
    let dir = scratch("hostile-visibility");
    let rt = runtime()?;
    let mut c = Checks::new("7 visibility and semantics");
    let log = dir.join("learner.log");
    let mut l = start_learner(&dir.join("data"), free_port(), free_port(), 600.0, &log)?;
    let r =
        await_serving(&rt, &mut l, &log, Duration::from_secs(30)).map_err(anyhow::Error::msg)?;
    for id in ["vis", "vis-nan"] {
        rt.block_on(r.create(id, raw::spec(raw::SMALL_TOML)))
            .map_err(|s| anyhow::anyhow!("create {id}: {}", raw::show(&s)))?;
    }
    let od = obs_dim(&rt, &r, "vis")?;
    rt.block_on(async {
        // Visible right after the ack.
        let a = r.push(&raw::batch("vis", 1, 1, 500, od, Some(0.5))).await;
        c.check(
            matches!(&a, Ok(a) if a.accepted == 500),
            format!("push of 500: {}", raw::outcome(&a)),
        );
        let s = r.get_experiment("vis").await;
        match &s {
            Ok(s) => {
                let w = s.workers.iter().find(|w| w.worker_id == 1);
                c.check(
                    s.transitions_accepted == 500,
                    format!(
                        "transitions_accepted is 500 right after the ack; got {}",
                        s.transitions_accepted
                    ),
                );
                c.check(
                    w.is_some_and(|w| w.accepted_transitions == 500),
                    format!(
                        "worker 1's accepted_transitions is 500 right after the ack; got {:?}",
                        w.map(|w| w.accepted_transitions)
                    ),
                );
            }
            Err(e) => {
                c.check(false, format!("GetExperiment(vis): {}", raw::show(e)));
            }
        }

        // No avg_reward on the wire: NaN, not 0.
        let a = r.push(&raw::batch("vis-nan", 2, 1, 10, od, None)).await;
        c.check(
            a.is_ok(),
            format!("push without avg_reward: {}", raw::outcome(&a)),
        );
        let t = Instant::now();
        let mut last = None;
        while t.elapsed() < Duration::from_secs(5) {
            if let Ok(s) = r.get_experiment("vis-nan").await
                && let Some(w) = s.workers.iter().find(|w| w.worker_id == 2)
            {
                last = Some((w.avg_reward, s.best_avg_reward));
                break;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        match last {
            Some((w, best)) => {
                c.check(
                    w.is_nan(),
                    format!("worker avg_reward with no report is NaN; got {w}"),
                );
                c.check(
                    best.is_nan(),
                    format!("best_avg_reward with no report is NaN; got {best}"),
                );
            }
            None => {
                c.check(false, "worker 2 of vis-nan is listed within 5 s");
            }
        }

        // The largest sequence number.
        let b = raw::batch("vis", 3, u64::MAX, 10, od, Some(0.5));
        let a = r.push(&b).await;
        c.check(
            matches!(&a, Ok(a) if a.accepted == 10 && !a.duplicate),
            format!(
                "sequence u64::MAX is accepted; got {}",
                match &a {
                    Ok(a) => format!("accepted {} duplicate {}", a.accepted, a.duplicate),
                    Err(s) => raw::show(s),
                }
            ),
        );
        let a = r.push(&b).await;
        c.check(
            matches!(&a, Ok(a) if a.accepted == 0 && a.duplicate),
            format!(
                "its resend is a duplicate; got {}",
                match &a {
                    Ok(a) => format!("accepted {} duplicate {}", a.accepted, a.duplicate),
                    Err(s) => raw::show(s),
                }
            ),
        );
    });
    c.check(l.proc.running(), "the learner process is alive");
    c.finish();
    Ok(())
}

#[test]
fn reflection_v1_and_v1alpha() -> Result<()> {
    let _g = serial();
    let dir = scratch("hostile-reflection");
    let rt = runtime()?;
    let mut c = Checks::new("8 reflection");
    let log = dir.join("learner.log");
    let mut l = start_learner(&dir.join("data"), free_port(), free_port(), 600.0, &log)?;
    let r =
        await_serving(&rt, &mut l, &log, Duration::from_secs(30)).map_err(anyhow::Error::msg)?;
    let ch = r.channel.clone();
    let (v1, v1alpha) = rt.block_on(async move {
        use tonic_reflection::pb::{v1, v1alpha};
        let a = async {
            let mut cl = v1::server_reflection_client::ServerReflectionClient::new(ch.clone());
            let req = v1::ServerReflectionRequest {
                host: String::new(),
                message_request: Some(v1::server_reflection_request::MessageRequest::ListServices(
                    String::new(),
                )),
            };
            let mut s = cl
                .server_reflection_info(tokio_stream::iter([req]))
                .await?
                .into_inner();
            let m = s
                .message()
                .await?
                .ok_or_else(|| Status::internal("no answer"))?;
            match m.message_response {
                Some(v1::server_reflection_response::MessageResponse::ListServicesResponse(l)) => {
                    Ok::<_, Status>(l.service.into_iter().map(|s| s.name).collect::<Vec<_>>())
                }
                other => Err(Status::internal(format!("unexpected answer {other:?}"))),
            }
        }
        .await;
        let b = async {
            let mut cl = v1alpha::server_reflection_client::ServerReflectionClient::new(ch.clone());
            let req = v1alpha::ServerReflectionRequest {
                host: String::new(),
                message_request: Some(
                    v1alpha::server_reflection_request::MessageRequest::ListServices(String::new()),
                ),
            };
            let mut s = cl
                .server_reflection_info(tokio_stream::iter([req]))
                .await?
                .into_inner();
            let m = s
                .message()
                .await?
                .ok_or_else(|| Status::internal("no answer"))?;
            match m.message_response {
                Some(
                    v1alpha::server_reflection_response::MessageResponse::ListServicesResponse(l),
                ) => Ok::<_, Status>(l.service.into_iter().map(|s| s.name).collect::<Vec<_>>()),
                other => Err(Status::internal(format!("unexpected answer {other:?}"))),
            }
        }
        .await;
        (a, b)
    });
    for (name, res) in [
        ("grpc.reflection.v1", v1),
        ("grpc.reflection.v1alpha", v1alpha),
    ] {
        c.check(
            matches!(&res, Ok(l) if l.iter().any(|s| s == "concerto.v1.LearnerService")),
            format!(
                "{name} list_services lists concerto.v1.LearnerService; got {}",
                match &res {
                    Ok(l) => format!("{l:?}"),
                    Err(s) => raw::show(s),
                }
            ),
        );
    }
    c.finish();
    Ok(())
}
