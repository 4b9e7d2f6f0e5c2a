//! `concerto baseline`: every classical-only cell of Table 3 (PID at 1000 and 2000 Hz) and Table 4
//! (PI and PD at 1000 Hz), 4000 steps each, averaged over steps 1000..4000.

use anyhow::Result;
use clap::Args;
use concerto_control::{ClassicalRate, ControllerKind};
use concerto_plant::{BenchRealism, NamedCondition, PlantParams};
use serde::Serialize;

use concerto_experiment::{classical_episode, paper};
use rayon::prelude::*;

#[derive(Args, Debug)]
pub struct BaselineArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Steps per run.
    #[arg(long, default_value_t = 4000)]
    pub steps: u64,
}

#[derive(Serialize, Debug, Clone)]
pub struct Row {
    pub condition: String,
    pub controller: ControllerKind,
    pub rate_hz: u32,
    pub avg_reward: Option<f64>,
    pub paper: Option<f64>,
    pub terminated: bool,
}

/// The 16 cells, in Table 3/4 order: per condition PID 1000, PID 2000, PI 1000, PD 1000.
pub fn cells() -> Vec<(NamedCondition, ControllerKind, ClassicalRate)> {
    let mut v = Vec::new();
    for c in NamedCondition::TABLE1 {
        v.push((c, ControllerKind::Pid, ClassicalRate::Hz1000));
        v.push((c, ControllerKind::Pid, ClassicalRate::Hz2000));
        v.push((c, ControllerKind::Pi, ClassicalRate::Hz1000));
        v.push((c, ControllerKind::Pd, ClassicalRate::Hz1000));
    }
    v
}

/// Every cell's episode; the 16 are independent, so rayon runs them over the cores (collected in
/// cell order: the same table on any number of cores).
pub fn rows(params: &PlantParams, steps: u64) -> Result<Vec<Row>> {
    let realism = BenchRealism::default();
    cells()
        .into_par_iter()
        .map(|(c, kind, rate)| {
            let condition = c.condition().expect("Table 1 condition");
            let s = classical_episode(&condition, params, &realism, kind, rate, None, steps)?;
            Ok(Row {
                condition: c.to_string(),
                controller: kind,
                rate_hz: rate.hz(),
                avg_reward: s.avg_reward,
                paper: paper::classical_value(c, kind.as_str(), rate.hz()),
                terminated: s.terminated,
            })
        })
        .collect()
}

pub fn run(a: BaselineArgs) -> Result<()> {
    let rows = rows(&PlantParams::default(), a.steps)?;
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({ "rows": rows }))?
        );
        return Ok(());
    }
    println!(
        "{:<18} {:<10} {:>8} {:>10} {:>8} {:>7}",
        "condition", "controller", "rate_hz", "avg_reward", "paper", "ratio"
    );
    for r in &rows {
        let avg = r.avg_reward.map_or("-".into(), |v| format!("{v:.4}"));
        let paper = r.paper.map_or("-".into(), |v| format!("{v:.4}"));
        let ratio = match (r.avg_reward, r.paper) {
            (Some(a), Some(p)) => format!("{:.2}", a / p),
            _ => "-".into(),
        };
        let term = if r.terminated { "  TERMINATED" } else { "" };
        println!(
            "{:<18} {:<10} {:>8} {:>10} {:>8} {:>7}{term}",
            r.condition,
            r.controller.as_str(),
            r.rate_hz,
            avg,
            paper,
            ratio
        );
    }
    Ok(())
}
