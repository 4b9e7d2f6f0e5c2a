//! `concerto simulate`: one classical-controller episode, its scores and an optional CSV trace.

use std::io::{BufWriter, Write};
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use concerto_control::{
    ClassicalRate, ControllerKind, EpisodeStats, EpisodeSummary, classical_loop,
};
use concerto_plant::{DEG, DT, Plant};
use serde::Serialize;

use crate::args::ConditionArgs;

#[derive(Args, Debug)]
pub struct SimulateArgs {
    #[command(flatten)]
    pub condition: ConditionArgs,
    /// Classical controller (Table 2 gains).
    #[arg(long, default_value = "pid")]
    pub controller: ControllerKind,
    /// 1000: update on even slots, zero torque on odd slots; 2000: update every slot.
    #[arg(long, default_value_t = 1000)]
    pub rate: u32,
    /// Number of 0.5 ms steps.
    #[arg(long, default_value_t = 4000)]
    pub steps: u64,
    /// Write one row per step k = 0..N: the state at t_k, the torque applied over [t_k, t_k+1)
    /// (zero on the last row) and r at t_k.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Report {
    condition: String,
    controller: ControllerKind,
    rate_hz: u32,
    #[serde(flatten)]
    summary: EpisodeSummary,
    max_abs_theta_deg: f64,
}

pub fn run(a: SimulateArgs) -> Result<()> {
    let (condition, params, realism) = a.condition.resolve()?;
    let rate = ClassicalRate::from_hz(a.rate)?;
    let mut cl = classical_loop(
        &params,
        &realism,
        &condition,
        a.controller,
        None,
        rate,
        None,
    )?;
    let mut trace = match &a.trace {
        Some(p) => {
            let f = std::fs::File::create(p)
                .with_context(|| format!("cannot create {}", p.display()))?;
            let mut w = BufWriter::new(f);
            writeln!(w, "{}", trace_header())?;
            Some(w)
        }
        None => None,
    };
    let mut stats = EpisodeStats::table3(a.steps);
    let mut max_theta = 0.0f64;
    let mut cost_now = 0.0;
    for _ in 0..a.steps {
        let k = cl.step_index();
        let state = *cl.plant().inner().state();
        let out = cl.step([0.0; 4])?;
        if let Some(w) = trace.as_mut() {
            write_row(w, k, &state, &out.torque, cost_now)?;
        }
        cost_now = out.cost;
        let s = cl.plant().inner().state();
        max_theta = s[8..12].iter().fold(max_theta, |m, t| m.max(t.abs()));
        stats.record(&out);
        if out.terminated {
            break;
        }
    }
    if let Some(mut w) = trace {
        let state = *cl.plant().inner().state();
        write_row(&mut w, cl.plant().steps(), &state, &[0.0; 4], cost_now)?;
        w.flush()?;
    }
    let report = Report {
        condition: condition.name.to_string(),
        controller: a.controller,
        rate_hz: a.rate,
        summary: stats.summary(),
        max_abs_theta_deg: max_theta / DEG,
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_text(&report);
    }
    Ok(())
}

fn print_text(r: &Report) {
    let s = &r.summary;
    println!(
        "condition {}  controller {} at {} Hz  steps {}",
        r.condition, r.controller, r.rate_hz, s.steps
    );
    match s.avg_reward {
        Some(v) => println!(
            "average reward (cost, steps {}..{}): {v:.4}",
            s.window[0], s.window[1]
        ),
        None => println!("average reward: no steps in the window"),
    }
    if let Some(e) = s.mean_abs_error_deg {
        println!(
            "mean |E| per wing (deg): {:.2} / {:.2} / {:.2} / {:.2}",
            e[0], e[1], e[2], e[3]
        );
    }
    println!("max |theta| (deg): {:.1}", r.max_abs_theta_deg);
    match s.terminated_at {
        Some(k) => println!("terminated: yes, a tracking error passed 90 deg at step {k}"),
        None => println!("terminated: no"),
    }
}

fn trace_header() -> String {
    let mut cols = vec!["step".to_string(), "t".to_string()];
    for name in ["phi", "phi_dot", "theta", "theta_dot", "torque"] {
        cols.extend((1..=4).map(|i| format!("{name}{i}")));
    }
    cols.push("reward".into());
    cols.join(",")
}

fn write_row(
    w: &mut impl Write,
    k: u64,
    state: &[f64; 16],
    torque: &[f64; 4],
    cost: f64,
) -> Result<()> {
    // `{}` prints the shortest decimal that parses back to the same f64.
    write!(w, "{k},{}", k as f64 * DT)?;
    for v in state.iter().chain(torque.iter()) {
        write!(w, ",{v}")?;
    }
    writeln!(w, ",{cost}")?;
    Ok(())
}
