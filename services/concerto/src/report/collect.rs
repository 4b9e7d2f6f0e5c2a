//! Reading run directories: summary.json, config.json, metrics.csv, terminations.csv.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use concerto_experiment::RunConfig;
pub use concerto_experiment::Summary;

use crate::train::metrics_csv;

#[derive(Debug, Clone)]
pub struct Run {
    pub summary: Summary,
    pub preset: String,
    pub controller: String,
    /// `off`, `faithful` or `guarded`.
    pub composer: String,
    /// `mlp` or `concerto`.
    pub actor: String,
    /// (env step, running average) from metrics.csv.
    pub curve: Vec<(u64, f64)>,
    pub first_termination: Option<u64>,
    /// SAC updates skipped as non-finite, from the last metrics.csv row (0 for older runs).
    pub skipped_updates: u64,
    /// Policy slots the safety supervisor took over, from the last metrics.csv row.
    pub overrides: u64,
}

/// A config enum's name as config.json spells it (`"concerto"`, `"pid_rl"`, `"guarded"`).
fn serde_name<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// The actor a preset builds when `--actor` is not given.
pub fn preset_actor(preset: &str) -> String {
    concerto_sac::preset(preset)
        .ok()
        .map(|c| serde_name(&c.actor))
        .unwrap_or_default()
}

impl Run {
    /// The run's length for grouping: env steps rounded down to a thousand. An embedded run stops
    /// at exactly `--steps`; a farm experiment stops with the batch that crossed `max_env_steps`,
    /// a few dozen steps later and differently per run — both are the same length in a table.
    pub fn length_class(&self) -> u64 {
        self.summary.env_steps / 1000 * 1000
    }

    /// Ran the preset's own actor (not an `--actor` comparison run).
    pub fn preset_actor(&self) -> bool {
        self.actor == preset_actor(&self.preset)
    }

    /// Drawdown after the best: final running average over the best, minus one.
    pub fn drawdown(&self) -> Option<f64> {
        Some(self.summary.final_avg_reward? / self.summary.best_avg_reward? - 1.0)
    }
}

fn read_run(dir: &Path) -> Result<Run> {
    let summary: Summary = serde_json::from_slice(&std::fs::read(dir.join("summary.json"))?)
        .with_context(|| format!("{}/summary.json", dir.display()))?;
    let cfg: RunConfig = serde_json::from_slice(&std::fs::read(dir.join("config.json"))?)
        .with_context(|| format!("{}/config.json", dir.display()))?;
    // A run without metrics.csv (a learner's experiment) has no curve.
    let rows = metrics_csv::read(&dir.join("metrics.csv")).unwrap_or_default();
    let curve = rows.iter().map(|r| (r.step, r.avg_reward)).collect();
    let last = rows.last();
    let skipped_updates = last.map_or(0, |r| r.skipped_updates);
    let overrides = last.map_or(0, |r| r.supervisor_overrides);
    let first_termination = std::fs::read_to_string(dir.join("terminations.csv"))
        .ok()
        .and_then(|t| {
            t.lines()
                .nth(1)
                .and_then(|l| l.split(',').next()?.parse().ok())
        });
    Ok(Run {
        summary,
        composer: cfg
            .learner
            .composer
            .as_ref()
            .map_or("off".to_string(), |c| serde_name(&c.mode)),
        controller: serde_name(&cfg.rollout.controller),
        actor: serde_name(&cfg.sac.actor),
        preset: cfg.preset,
        curve,
        first_termination,
        skipped_updates,
        overrides,
    })
}

/// A run directory without summary.json: the run stopped with an error (its log says which).
#[derive(Debug, Clone)]
pub struct Aborted {
    pub name: String,
    /// Last metrics.csv row: env step, running average, α.
    pub last_step: u64,
    pub last_avg: f64,
    pub last_alpha: f64,
    /// The last line of `<dir>.log`, if there is one.
    pub error: String,
}

/// Run directories that have metrics.csv but no summary.json, sorted by path.
pub fn aborted(root: &Path) -> Result<Vec<Aborted>> {
    let root = &runs_dir(root);
    let mut out = Vec::new();
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("metrics.csv").exists() && !p.join("summary.json").exists())
        .collect();
    dirs.sort();
    for d in dirs {
        let rows = metrics_csv::read(&d.join("metrics.csv"))?;
        let last = rows.last();
        let log = d.with_extension("log");
        let error = std::fs::read_to_string(&log)
            .ok()
            .and_then(|t| {
                t.lines()
                    .rev()
                    .find(|l| !l.trim().is_empty())
                    .map(|l| l.trim().to_string())
            })
            .unwrap_or_default();
        out.push(Aborted {
            name: d
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            last_step: last.map_or(0, |r| r.step),
            last_avg: last.map_or(f64::NAN, |r| r.avg_reward),
            last_alpha: last.map_or(f64::NAN, |r| f64::from(r.alpha)),
            error,
        });
    }
    Ok(out)
}

/// Where the runs under `root` are: `root` itself, or a learner's data directory's
/// `experiments/` (each finished experiment there holds summary.json and config.json).
pub fn runs_dir(root: &Path) -> PathBuf {
    let learner = root.join("experiments");
    if learner.is_dir() {
        learner
    } else {
        root.to_path_buf()
    }
}

/// Every subdirectory of `root` (or of a learner data directory's `experiments/`) that holds a
/// finished run, sorted by path.
pub fn collect(root: &Path) -> Result<Vec<Run>> {
    let root = &runs_dir(root);
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .with_context(|| format!("cannot read {}", root.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("summary.json").exists())
        .collect();
    dirs.sort();
    dirs.iter().map(|d| read_run(d)).collect()
}
