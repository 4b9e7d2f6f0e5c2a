//! `concerto simulate`: one episode of a classical controller alone, or interleaved with a stored
//! policy (`--policy`), its scores and an optional CSV trace that also records the observation of
//! every step: the reference a bench host's observation builder and policy runtime are checked
//! against (docs/bench-host.md).

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use concerto_control::{
    ClassicalRate, ControllerKind, EpisodeStats, EpisodeSummary, classical_loop,
};
use concerto_experiment::RunConfig;
use concerto_plant::{DEG, Plant};
use concerto_rollout::{Flight, RolloutConfig, build_loop};
use concerto_sac::Policy;
use serde::Serialize;

use crate::args::ConditionArgs;
use crate::policy::load_policy;

mod trace;
use trace::{Row, owner_name, trace_header};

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
    /// Low-pass the classical controller's derivative term over N of its updates (weight 1/N;
    /// docs/bench-host.md §2). Without --policy only: a flown policy's partner is its run's.
    #[arg(long, value_name = "N", conflicts_with = "policy")]
    pub derivative_filter: Option<u32>,
    /// Number of 0.5 ms steps.
    #[arg(long, default_value_t = 4000)]
    pub steps: u64,
    /// Write one row per step k = 0..N: the state at t_k, the torque applied over [t_k, t_k+1)
    /// (zero on the last row), r at t_k, the slot's owner and the observation (eqs 95–97) built at
    /// the start of step k.
    #[arg(long)]
    pub trace: Option<PathBuf>,
    /// Fly a stored policy (a run directory, a learner's experiment directory or a policy store)
    /// in the odd slots, interleaved with --controller at 1000 Hz and the safety supervisor; the
    /// rollout settings come from DIR/config.json when there is one.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// The stored version to fly (0 = the latest).
    #[arg(long, default_value_t = 0, requires = "policy")]
    pub version: u64,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Report {
    condition: String,
    controller: ControllerKind,
    rate_hz: u32,
    /// The stored policy version flown in the odd slots (`--policy`), if any.
    policy_version: Option<u64>,
    #[serde(flatten)]
    summary: EpisodeSummary,
    max_abs_theta_deg: f64,
}

/// The rollout settings of a stored run: DIR/config.json's `rollout` (a `concerto train` run), or
/// those of DIR/experiment.json's spec as the learner resolved it (a learner's experiment: its
/// supervisor, angle filter and partner's derivative filter, as its workers fly them), else the
/// defaults with the policy's n and m; the partner is `controller` either way.
fn rollout_of(dir: &Path, policy: &Policy, controller: ControllerKind) -> Result<RolloutConfig> {
    let path = dir.join("config.json");
    let spec_path = dir.join("experiment.json");
    let mut cfg = if path.exists() {
        let c: RunConfig = serde_json::from_slice(&std::fs::read(&path)?)
            .with_context(|| format!("{} is not a run configuration", path.display()))?;
        c.rollout
    } else if spec_path.exists() {
        let spec: concerto_experiment::RunSpec =
            serde_json::from_slice(&std::fs::read(&spec_path)?)
                .with_context(|| format!("{} is not an experiment spec", spec_path.display()))?;
        let limits = concerto_experiment::Limits {
            max_replay_bytes: u64::MAX, // nothing is allocated here
            ..Default::default()
        };
        spec.resolve(&limits)
            .map_err(|e| anyhow::anyhow!("{}: {e}", spec_path.display()))?
            .config
            .rollout
    } else {
        let l = policy.spec().layout;
        RolloutConfig {
            n_ref: l.n_ref,
            m_hist: l.m_hist,
            angle_filter_slots: l.angle_filter_slots,
            ..RolloutConfig::default()
        }
    };
    cfg.controller = controller.as_str().parse().map_err(anyhow::Error::msg)?;
    if cfg.layout() != policy.spec().layout {
        bail!(
            "{}: the rollout's observation ({:?}) is not the policy's ({:?})",
            path.display(),
            cfg.layout(),
            policy.spec().layout
        );
    }
    Ok(cfg)
}

pub fn run(a: SimulateArgs) -> Result<()> {
    let (condition, params, realism) = a.condition.resolve()?;
    let rate = ClassicalRate::from_hz(a.rate)?;
    let stored = match &a.policy {
        Some(dir) => {
            if rate != ClassicalRate::Hz1000 {
                bail!("--policy interleaves with the classical controller at 1000 Hz; drop --rate");
            }
            Some(load_policy(dir, a.version)?)
        }
        None => None,
    };
    let mut flight = match (&stored, &a.policy) {
        (Some(s), Some(dir)) => {
            let cfg = rollout_of(dir, &s.policy, a.controller)?;
            let cl = build_loop(&cfg, &condition, &params, &realism)?;
            Flight::new(cl, cfg.layout(), cfg.torque_scale, Some(&s.policy))
        }
        _ => {
            // Without a policy the observation is the default rollout's (what a default policy
            // in the odd slots would see).
            let cfg = RolloutConfig::default();
            let cl = classical_loop(
                &params,
                &realism,
                &condition,
                a.controller,
                rate,
                a.derivative_filter,
            )?;
            Flight::new(cl, cfg.layout(), cfg.torque_scale, None)
        }
    };
    let mut trace = match &a.trace {
        Some(p) => {
            let f = std::fs::File::create(p)
                .with_context(|| format!("cannot create {}", p.display()))?;
            let mut w = BufWriter::new(f);
            writeln!(w, "{}", trace_header(flight.observation().len()))?;
            Some(w)
        }
        None => None,
    };
    let mut stats = EpisodeStats::table3(a.steps);
    let mut max_theta = 0.0f64;
    let mut cost_now = 0.0;
    for _ in 0..a.steps {
        let k = flight.closed_loop().step_index();
        let state = *flight.closed_loop().plant().inner().state();
        let measured = flight.closed_loop().measure();
        let obs = flight.observation().to_vec();
        let out = flight.step()?;
        if let Some(w) = trace.as_mut() {
            let owner = if out.overridden {
                "supervisor"
            } else {
                owner_name(out.owner)
            };
            let row = Row {
                k,
                state: &state,
                torque: &out.torque,
                cost: cost_now,
                owner,
                measured: &measured,
                obs: &obs,
            };
            row.write(w)?;
        }
        cost_now = out.cost;
        let s = flight.closed_loop().plant().inner().state();
        max_theta = s[8..12].iter().fold(max_theta, |m, t| m.max(t.abs()));
        stats.record(&out);
        if out.terminated {
            break;
        }
    }
    if let Some(mut w) = trace {
        let cl = flight.closed_loop();
        let state = *cl.plant().inner().state();
        let row = Row {
            k: cl.plant().steps(),
            state: &state,
            torque: &[0.0; 4],
            cost: cost_now,
            owner: owner_name(cl.next_owner()),
            measured: &cl.measure(),
            obs: flight.observation(),
        };
        row.write(&mut w)?;
        w.flush()?;
    }
    let report = Report {
        condition: condition.name.to_string(),
        controller: a.controller,
        rate_hz: a.rate,
        policy_version: stored.as_ref().map(|s| s.version),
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
    let policy = r.policy_version.map_or(String::new(), |v| {
        format!(" interleaved with policy version {v}")
    });
    println!(
        "condition {}  controller {} at {} Hz{policy}  steps {}",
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
