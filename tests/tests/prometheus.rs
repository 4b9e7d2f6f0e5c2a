//! A real Prometheus server (Debian's `/usr/bin/prometheus`) scrapes a learner fed by two workers.
//! Its HTTP API must show the experiment's series with the right labels and values, and every PromQL
//! expression of the Grafana dashboard (`deploy/grafana/dashboards/concerto.json`) must return at
//! least one series from it: the dashboard is tested against the real endpoint. The metric families
//! the learner exposes must be exactly those docs/service.md lists.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use concerto_integration::*;
use serde_json::Value;

const EXPERIMENT: &str = "prom";
const WORKERS: u32 = 2;
/// The scrape job name of deploy/prometheus/prometheus.yml, which the dashboard's `up` panel uses.
const JOB: &str = "concerto-learner";

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

fn prometheus_binary() -> Result<PathBuf> {
    let p = std::env::var_os("PROMETHEUS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/prometheus"));
    ensure!(
        p.exists(),
        "{} not found: this test needs a real Prometheus server; install it with \
         `apt-get install prometheus` (.ci/run does), or point PROMETHEUS at a binary",
        p.display()
    );
    Ok(p)
}

/// Start Prometheus on a free loopback port, scraping `target` every second.
fn start_prometheus(dir: &Path, target: &str) -> Result<(Proc, String)> {
    let bin = prometheus_binary()?;
    let port = free_port();
    let cfg = dir.join("prometheus.yml");
    std::fs::write(
        &cfg,
        format!(
            "global:\n  scrape_interval: 1s\n  evaluation_interval: 1s\n\
             scrape_configs:\n  - job_name: {JOB}\n    static_configs:\n      - targets: [\"{target}\"]\n"
        ),
    )?;
    let log = std::fs::File::create(dir.join("prometheus.log"))?;
    let child = Command::new(&bin)
        .arg(format!("--config.file={}", cfg.display()))
        .arg(format!(
            "--storage.tsdb.path={}",
            dir.join("tsdb").display()
        ))
        .arg(format!("--web.listen-address=127.0.0.1:{port}"))
        .stdout(Stdio::from(log.try_clone()?))
        .stderr(Stdio::from(log))
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))?;
    Ok((
        Proc {
            child,
            name: "prometheus".into(),
        },
        format!("http://127.0.0.1:{port}"),
    ))
}

struct Api {
    agent: ureq::Agent,
    base: String,
}

impl Api {
    fn new(base: String) -> Self {
        let agent = ureq::Agent::config_builder()
            .timeout_global(Some(Duration::from_secs(10)))
            .http_status_as_error(false)
            .build()
            .into();
        Api { agent, base }
    }

    /// GET `path` with `params`; the `data` of a `success` answer.
    fn get(&self, path: &str, params: &[(&str, &str)]) -> Result<Value> {
        let mut req = self.agent.get(format!("{}{path}", self.base));
        for (k, v) in params {
            req = req.query(k, v);
        }
        let body = req
            .call()
            .with_context(|| format!("GET {path}"))?
            .body_mut()
            .read_to_string()?;
        let v: Value =
            serde_json::from_str(&body).with_context(|| format!("GET {path}: {body}"))?;
        ensure!(v["status"] == "success", "GET {path} {params:?}: {body}");
        Ok(v["data"].clone())
    }

    /// An instant query: (labels, value) of each series of a vector result.
    fn query(&self, q: &str) -> Result<Vec<(Value, f64)>> {
        let d = self.get("/api/v1/query", &[("query", q)])?;
        ensure!(
            d["resultType"] == "vector",
            "`{q}` gave a {} result, expected a vector",
            d["resultType"]
        );
        d["result"]
            .as_array()
            .map(Vec::as_slice)
            .unwrap_or_default()
            .iter()
            .map(|s| {
                let v = s["value"][1].as_str().unwrap_or_default();
                let v: f64 = v
                    .parse()
                    .with_context(|| format!("`{q}`: value `{v}` of {s}"))?;
                Ok((s["metric"].clone(), v))
            })
            .collect()
    }

    /// The single value of `q`, if it has exactly one series.
    fn scalar(&self, q: &str) -> Result<Option<f64>> {
        let r = self.query(q)?;
        Ok((r.len() == 1).then(|| r[0].1))
    }

    fn target_health(&self) -> Result<String> {
        let d = self.get("/api/v1/targets", &[])?;
        Ok(d["activeTargets"]
            .as_array()
            .and_then(|a| a.first())
            .and_then(|t| t["health"].as_str())
            .unwrap_or("none")
            .to_string())
    }
}

/// Poll `check` (which says what is still missing) until it returns `None` or `timeout` passes.
fn eventually(timeout: Duration, mut check: impl FnMut() -> Result<Option<String>>) -> Result<()> {
    let t = Instant::now();
    let mut last = String::from("not checked");
    while t.elapsed() < timeout {
        match check() {
            Ok(None) => return Ok(()),
            Ok(Some(missing)) => last = missing,
            Err(e) => last = format!("{e:#}"),
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    bail!("still not true after {timeout:?}: {last}")
}

/// Every PromQL expression of a Grafana dashboard (panel targets, rows' panels, query variables).
fn dashboard_expressions(d: &Value) -> Vec<String> {
    fn panels(ps: &Value, out: &mut Vec<String>) {
        for p in ps.as_array().map(Vec::as_slice).unwrap_or_default() {
            for t in p["targets"]
                .as_array()
                .map(Vec::as_slice)
                .unwrap_or_default()
            {
                if let Some(e) = t["expr"].as_str() {
                    out.push(e.to_string());
                }
            }
            panels(&p["panels"], out);
        }
    }
    let mut out = Vec::new();
    panels(&d["panels"], &mut out);
    out
}

/// Grafana's template variables as this test binds them: one experiment.
fn bind(expr: &str) -> String {
    expr.replace("${experiment}", EXPERIMENT)
        .replace("$experiment", EXPERIMENT)
}

/// The metric family names in the learner's exposition (`# TYPE name kind` lines).
fn exposed_families(text: &str) -> BTreeSet<String> {
    text.lines()
        .filter_map(|l| l.strip_prefix("# TYPE "))
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_string)
        .collect()
}

/// The `concerto_*` names in docs/service.md's Metrics section.
fn documented_families() -> Result<BTreeSet<String>> {
    let doc = std::fs::read_to_string(repo().join("docs/service.md"))?;
    let start = doc
        .find("\n## Metrics")
        .context("docs/service.md has no `## Metrics` section")?;
    let rest = &doc[start + 1..];
    let section = &rest[..rest[3..].find("\n## ").map_or(rest.len(), |i| i + 3)];
    let mut names = BTreeSet::new();
    for (i, _) in section.match_indices("concerto_") {
        let name: String = section[i..]
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect();
        names.insert(name);
    }
    Ok(names)
}

/// (worker label, value) of each series of `q`, by worker.
fn by_worker(api: &Api, q: &str) -> Result<Vec<(String, f64)>> {
    let mut v: Vec<(String, f64)> = api
        .query(q)?
        .into_iter()
        .map(|(m, v)| (m["worker"].as_str().unwrap_or("?").to_string(), v))
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(v)
}

/// What Prometheus and the learner's status `s` disagree on, if anything: the experiment's counts
/// and gauges, each worker's average cost, and the per-worker counts adding up.
fn disagreement(api: &Api, s: &Value) -> Result<Option<String>> {
    let e = format!("{{experiment=\"{EXPERIMENT}\"}}");
    let mut out = Vec::new();
    for (metric, key) in [
        (
            "concerto_transitions_accepted_total",
            "transitions_accepted",
        ),
        ("concerto_sac_updates_total", "learner_step"),
        ("concerto_policy_version", "policy_version"),
        ("concerto_replay_size", "replay_size"),
    ] {
        let got = api.scalar(&format!("{metric}{e}"))?;
        if got != Some(u(s, key) as f64) {
            out.push(format!("{metric} {got:?} vs status {key} {}", u(s, key)));
        }
    }
    // serde_json (without float_roundtrip) may parse the status' values one ulp off.
    let close = |a: f64, b: Option<f64>| b.is_some_and(|b| (a - b).abs() <= 1e-12 * a.abs());
    let best = api.scalar(&format!("concerto_best_avg_reward{e}"))?;
    if !best.is_some_and(|b| close(b, s["best_avg_reward"].as_f64())) {
        out.push(format!(
            "concerto_best_avg_reward {best:?} vs status {}",
            s["best_avg_reward"]
        ));
    }
    let workers = s["workers"]
        .as_array()
        .map(Vec::as_slice)
        .unwrap_or_default();
    for (w, v) in by_worker(api, &format!("concerto_avg_reward{e}"))? {
        let reported = workers
            .iter()
            .find(|x| x["worker_id"].as_u64().map(|i| i.to_string()).as_deref() == Some(w.as_str()))
            .and_then(|x| x["avg_reward"].as_f64());
        if !close(v, reported) {
            out.push(format!("worker {w} avg_reward {v} vs status {reported:?}"));
        }
    }
    let per_worker: f64 = by_worker(
        api,
        &format!("concerto_worker_transitions_accepted_total{e}"),
    )?
    .iter()
    .map(|x| x.1)
    .sum();
    if per_worker != u(s, "transitions_accepted") as f64 {
        out.push(format!(
            "per-worker transitions add up to {per_worker}, status says {}",
            u(s, "transitions_accepted")
        ));
    }
    Ok((!out.is_empty()).then(|| out.join("; ")))
}

#[test]
fn prometheus_scrapes_the_learner_and_every_dashboard_query_answers() -> Result<()> {
    let _g = serial();
    prometheus_binary()?;
    let (dir, mut learner, id) = learner_with_experiment("prometheus", EXPERIMENT, 0, 5.0)?;
    let mport = learner.metrics_port;
    ensure!(id == EXPERIMENT, "experiment id {id}");
    let (mut prom, base) = start_prometheus(&dir, &format!("127.0.0.1:{mport}"))?;
    let api = Api::new(base);
    eventually(Duration::from_secs(60), || {
        ensure!(prom.running(), "prometheus exited; see {}", dir.display());
        let h = api.target_health()?;
        Ok((h != "up").then(|| format!("scrape target health is `{h}`")))
    })?;

    let mut workers = spawn_workers(&learner.url, &id, WORKERS, 4000, &dir)?;
    for w in &mut workers {
        ensure!(
            w.wait(Duration::from_secs(180))?,
            "{} failed; see {}",
            w.name,
            dir.display()
        );
    }
    // The learner trains after it acknowledges a batch, so its last counts may land a moment after
    // the workers exit: poll until a fresh status and the latest scrape agree on everything.
    let mut agreed = None;
    eventually(Duration::from_secs(30), || {
        let s = status(&learner.url, &id)?;
        let m = disagreement(&api, &s)?;
        if m.is_none() {
            agreed = Some(s);
        }
        Ok(m)
    })?;
    let status = agreed.context("no agreeing status")?;
    ensure!(
        u(&status, "transitions_accepted") > 0
            && u(&status, "learner_step") > 0
            && u(&status, "policy_version") > 0,
        "the run trained nothing: {status}"
    );
    let e = format!("{{experiment=\"{EXPERIMENT}\"}}");
    let one = |name: &str| -> Result<f64> {
        api.scalar(&format!("{name}{e}"))?
            .with_context(|| format!("{name}{e}: not exactly one series"))
    };
    assert_eq!(one("concerto_batches_rejected_total")?, 0.0);
    assert_eq!(one("concerto_batches_duplicate_total")?, 0.0);
    assert_eq!(one("concerto_checkpoint_failures_total")?, 0.0);
    assert!(one("concerto_checkpoint_duration_seconds_count")? >= 1.0);
    let expected: Vec<String> = (0..WORKERS).map(|w| w.to_string()).collect();
    let avg = by_worker(&api, &format!("concerto_avg_reward{e}"))?;
    assert_eq!(
        avg.iter().map(|x| x.0.clone()).collect::<Vec<_>>(),
        expected,
        "concerto_avg_reward series: {avg:?}"
    );
    assert!(
        avg.iter().all(|(_, v)| v.is_finite() && *v > 0.0),
        "average costs should be finite and positive: {avg:?}"
    );
    let steps = by_worker(&api, &format!("concerto_worker_env_steps{e}"))?;
    assert_eq!(
        steps.iter().map(|x| x.0.clone()).collect::<Vec<_>>(),
        expected,
        "{steps:?}"
    );
    assert!(
        steps.iter().all(|(_, s)| *s > 0.0 && *s <= 4000.0),
        "{steps:?}"
    );

    // The dashboard against the real endpoint: its variable, then every expression.
    let dash_path = repo().join("deploy/grafana/dashboards/concerto.json");
    let dash: Value = serde_json::from_slice(&std::fs::read(&dash_path)?)
        .with_context(|| format!("{}", dash_path.display()))?;
    let vars = dash["templating"]["list"]
        .as_array()
        .map(Vec::as_slice)
        .unwrap_or_default();
    let exp_var = vars
        .iter()
        .find(|v| v["name"] == "experiment")
        .context("the dashboard has no `experiment` variable")?;
    assert_eq!(
        exp_var["query"].as_str(),
        Some("label_values(concerto_avg_reward, experiment)")
    );
    let values = api.get(
        "/api/v1/label/experiment/values",
        &[("match[]", "concerto_avg_reward")],
    )?;
    assert_eq!(values, serde_json::json!([EXPERIMENT]));
    let exprs = dashboard_expressions(&dash);
    assert!(exprs.len() >= 10, "only {} expressions", exprs.len());
    for want in [
        "concerto_avg_reward{",
        "concerto_best_avg_reward{",
        "rate(concerto_sac_updates_total{",
        "rate(concerto_transitions_accepted_total{",
        "concerto_policy_version{",
        "concerto_replay_size{",
        "concerto_batches_rejected_total{",
    ] {
        assert!(
            exprs.iter().any(|x| x.contains(want)),
            "the dashboard has no `{want}` query"
        );
    }
    eventually(Duration::from_secs(60), || {
        let mut empty = Vec::new();
        for x in &exprs {
            if api.query(&bind(x))?.is_empty() {
                empty.push(x.clone());
            }
        }
        Ok((!empty.is_empty()).then(|| format!("no series for {empty:?}")))
    })?;
    println!(
        "{} dashboard expressions each returned at least one series",
        exprs.len()
    );

    // The documentation lists exactly the families the learner exposes.
    let exposed = exposed_families(&scrape(mport)?);
    let documented = documented_families()?;
    assert_eq!(
        exposed, documented,
        "docs/service.md's Metrics section vs the learner's metric families"
    );

    prom.sigterm();
    assert!(
        prom.wait(Duration::from_secs(30))?,
        "prometheus exit status"
    );
    learner.proc.sigterm();
    assert!(learner.proc.wait(Duration::from_secs(60))?);
    Ok(())
}
