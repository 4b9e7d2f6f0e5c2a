//! Helpers for the cross-process tests: locate (or build) `target/release/concerto`, pick free
//! loopback ports, start learners and workers as child processes, read their status.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde_json::Value;

pub mod raw;

/// The tests share two cores: run them one at a time.
pub fn serial() -> MutexGuard<'static, ()> {
    static M: Mutex<()> = Mutex::new(());
    M.lock().unwrap_or_else(|e| e.into_inner())
}

pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// `target/release/concerto` (or under CARGO_TARGET_DIR), built once if missing.
pub fn binary() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let target = std::env::var_os("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| workspace().join("target"));
        let bin = target.join("release").join("concerto");
        if !bin.exists() {
            let st = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
                .args(["build", "--release", "-p", "concerto"])
                .current_dir(workspace())
                .status()
                .expect("cargo build");
            assert!(st.success(), "cargo build --release -p concerto failed");
        }
        bin
    })
    .clone()
}

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("free port")
}

/// A child process killed (SIGKILL) when dropped.
pub struct Proc {
    pub child: Child,
    pub name: String,
}

impl Proc {
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn sigterm(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
    }

    /// Wait for exit with a deadline; returns success.
    pub fn wait(&mut self, timeout: Duration) -> Result<bool> {
        let t = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait()? {
                return Ok(s.success());
            }
            if t.elapsed() > timeout {
                self.kill9();
                bail!("{} did not exit within {timeout:?}", self.name);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill9();
    }
}

pub fn spawn(name: &str, args: &[String], log: &Path) -> Result<Proc> {
    spawn_with_env(name, args, &[], log)
}

/// [`spawn`] with extra environment variables.
pub fn spawn_with_env(
    name: &str,
    args: &[String],
    env: &[(&str, &str)],
    log: &Path,
) -> Result<Proc> {
    let f = std::fs::File::create(log)?;
    let child = Command::new(binary())
        .args(args)
        .env("CONCERTO_LOG", "info")
        .envs(env.iter().copied())
        .stdout(Stdio::from(f.try_clone()?))
        .stderr(Stdio::from(f))
        .spawn()
        .with_context(|| format!("spawning {name}"))?;
    Ok(Proc {
        child,
        name: name.to_string(),
    })
}

pub struct Learner {
    pub proc: Proc,
    pub url: String,
    pub port: u16,
    pub metrics_port: u16,
}

pub fn start_learner(
    data: &Path,
    port: u16,
    metrics_port: u16,
    checkpoint_secs: f64,
    log: &Path,
) -> Result<Learner> {
    start_learner_with(data, port, metrics_port, checkpoint_secs, log, &[], &[])
}

/// [`start_learner`] with extra learner flags (`--idle-timeout-secs 3`, ...) and environment
/// variables (fault-injection hooks).
pub fn start_learner_with(
    data: &Path,
    port: u16,
    metrics_port: u16,
    checkpoint_secs: f64,
    log: &Path,
    extra_args: &[&str],
    env: &[(&str, &str)],
) -> Result<Learner> {
    let mut args: Vec<String> = vec![
        "learner".into(),
        "--listen".into(),
        format!("127.0.0.1:{port}"),
        "--data".into(),
        data.display().to_string(),
        "--metrics".into(),
        format!("127.0.0.1:{metrics_port}"),
        "--checkpoint-secs".into(),
        checkpoint_secs.to_string(),
    ];
    args.extend(extra_args.iter().map(|a| a.to_string()));
    let proc = spawn_with_env("learner", &args, env, log)?;
    Ok(Learner {
        proc,
        url: format!("http://127.0.0.1:{port}"),
        port,
        metrics_port,
    })
}

/// Run the CLI to completion and return stdout.
pub fn cli(args: &[&str]) -> Result<String> {
    let out = Command::new(binary()).args(args).output()?;
    if !out.status.success() {
        bail!(
            "concerto {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// [`cli`], retried for up to 30 s while the learner is not up yet (unreachable, or listing or
/// restoring its experiments); any other refusal is returned at once.
pub fn cli_when_up(args: &[&str]) -> Result<String> {
    let t = Instant::now();
    loop {
        match cli(args) {
            Err(e)
                if t.elapsed() < Duration::from_secs(30)
                    && [
                        "cannot connect",
                        "retry shortly",
                        "transport error",
                        "navailable",
                    ]
                    .iter()
                    .any(|m| format!("{e:#}").contains(m)) =>
            {
                std::thread::sleep(Duration::from_millis(200))
            }
            r => return r,
        }
    }
}

/// Create an experiment, retrying while the learner starts or restores.
pub fn create_experiment(url: &str, id: &str, config: &Path, seed: u64) -> Result<String> {
    let cfg = config.display().to_string();
    let seed = seed.to_string();
    cli_when_up(&[
        "experiment",
        "create",
        "--learner",
        url,
        "--id",
        id,
        "--config",
        &cfg,
        "--seed",
        &seed,
        "--condition",
        "40hz-standard",
    ])
}

pub fn status(url: &str, id: &str) -> Result<Value> {
    Ok(serde_json::from_str(&cli(&[
        "experiment",
        "status",
        "--learner",
        url,
        "--id",
        id,
    ])?)?)
}

/// Status, retrying for up to `timeout` (the learner may be restarting).
pub fn status_retry(url: &str, id: &str, timeout: Duration) -> Result<Value> {
    let t = Instant::now();
    loop {
        match status(url, id) {
            Ok(v) => return Ok(v),
            Err(e) if t.elapsed() > timeout => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

pub fn u(v: &Value, k: &str) -> u64 {
    v.get(k).and_then(Value::as_u64).unwrap_or(0)
}

pub fn worker_args(url: &str, id: &str, worker: u32, steps: u64, dir: &Path) -> Vec<String> {
    vec![
        "worker".into(),
        "--learner".into(),
        url.into(),
        "--experiment".into(),
        id.into(),
        "--worker-id".into(),
        worker.to_string(),
        "--steps".into(),
        steps.to_string(),
        "--batch".into(),
        "32".into(),
        "--status-file".into(),
        dir.join(format!("worker{worker}.json"))
            .display()
            .to_string(),
        "--out".into(),
        dir.join(format!("worker{worker}")).display().to_string(),
    ]
}

pub fn read_json(p: &Path) -> Result<Value> {
    Ok(serde_json::from_slice(
        &std::fs::read(p).with_context(|| format!("reading {}", p.display()))?,
    )?)
}

/// Poll `f` until it returns true or the deadline passes.
pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let t = Instant::now();
    while t.elapsed() < timeout {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    false
}

/// A scratch directory under target/ (kept for inspection on failure).
pub fn scratch(name: &str) -> PathBuf {
    let d = workspace()
        .join("target")
        .join("concerto-it")
        .join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

/// The small training config of the tests.
pub fn small_config(dir: &Path) -> PathBuf {
    let p = dir.join("small.toml");
    std::fs::write(&p, "[sac]\nlearning_starts = 256\nreplay_capacity = 100000\n\n[learner]\npublish_every_updates = 250\n").expect("config");
    p
}

/// HTTP GET of the metrics endpoint.
pub fn scrape(port: u16) -> Result<String> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port))?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n")?;
    let mut out = String::new();
    s.read_to_string(&mut out)?;
    Ok(out)
}

/// A scratch directory, a learner on free ports with `checkpoint_secs`, and an experiment `id` with
/// the small config: (scratch dir, learner, experiment id).
pub fn learner_with_experiment(
    name: &str,
    id: &str,
    seed: u64,
    checkpoint_secs: f64,
) -> Result<(PathBuf, Learner, String)> {
    let dir = scratch(name);
    let cfg = small_config(&dir);
    let learner = start_learner(
        &dir.join("data"),
        free_port(),
        free_port(),
        checkpoint_secs,
        &dir.join("learner.log"),
    )?;
    let id = create_experiment(&learner.url, id, &cfg, seed)?;
    Ok((dir, learner, id))
}

/// Workers `0..n` of experiment `id`, each a bounded run of `steps` (`worker_args`).
pub fn spawn_workers(url: &str, id: &str, n: u32, steps: u64, dir: &Path) -> Result<Vec<Proc>> {
    (0..n)
        .map(|w| {
            spawn(
                &format!("worker{w}"),
                &worker_args(url, id, w, steps, dir),
                &dir.join(format!("worker{w}.log")),
            )
        })
        .collect()
}
