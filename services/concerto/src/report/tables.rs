//! Markdown tables in the paper's shape. Avg rewards are the paper's cost (lower is better);
//! improvement = 1 − RL/baseline.

use std::fmt::Write;

use concerto_experiment::improvement;
use concerto_plant::NamedCondition;

use super::collect::Run;
use super::studies::{ablation_table, actor_table, pure_sac_table};
use crate::baseline::Row;

/// Table 3 "improvement over 1000 Hz / 2000 Hz PID", Table 4 "improvement" (PI, PD).
fn paper_improvement(c: NamedCondition, controller: &str) -> Option<(f64, Option<f64>)> {
    let i = NamedCondition::TABLE1.iter().position(|x| *x == c)?;
    match controller {
        "pid" => Some((
            [63.60, 72.35, 75.84, 74.26][i],
            Some([31.88, 55.88, 61.44, 64.11][i]),
        )),
        "pi" => Some(([42.93, 51.94, 53.50, 72.53][i], None)),
        "pd" => Some(([48.90, 77.83, 73.69, 68.22][i], None)),
        _ => None,
    }
}

fn baseline(rows: &[Row], c: NamedCondition, controller: &str, rate: u32) -> Option<f64> {
    rows.iter()
        .find(|r| {
            r.condition == c.as_str() && r.controller.as_str() == controller && r.rate_hz == rate
        })?
        .avg_reward
}

pub(super) fn stats(v: &[f64]) -> Option<(f64, f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    Some((mean, lo, hi))
}

pub(super) fn fmt_stats(v: &[f64], digits: usize, pct: bool) -> String {
    let f = |x: f64| {
        if pct {
            format!("{:.1} %", 100.0 * x)
        } else {
            format!("{x:.digits$}")
        }
    };
    match stats(v) {
        None => "–".into(),
        Some((m, _, _)) if v.len() == 1 => f(m),
        Some((m, lo, hi)) => format!("{} ({}–{}, n={})", f(m), f(lo), f(hi), v.len()),
    }
}

/// Runs of condition `c`, `preset` and `controller` with the preset's own actor and `composer`.
pub(super) fn select<'a>(
    runs: &'a [Run],
    c: NamedCondition,
    preset: &str,
    controller: &str,
    composer: &str,
) -> Vec<&'a Run> {
    runs.iter()
        .filter(|r| {
            r.summary.condition == c.as_str()
                && r.preset == preset
                && r.controller == controller
                && r.composer == composer
                && r.preset_actor()
        })
        .collect()
}

/// Distinct run lengths (`Run::length_class`), longest first.
pub(super) fn lengths(runs: &[Run]) -> Vec<u64> {
    let mut v: Vec<u64> = runs.iter().map(Run::length_class).collect();
    v.sort_unstable_by(|a, b| b.cmp(a));
    v.dedup();
    v
}

fn improvement_table(out: &mut String, runs: &[Run], rows: &[Row], preset: &str, controller: &str) {
    let with_2000 = controller == "pid";
    let _ = writeln!(
        out,
        "| condition | 1000 Hz {c} | {two}best avg reward (RL) | improvement vs 1000 Hz {c} (paper) | {two_imp}steps to paper target | eval (deterministic) | damage events | supervisor overrides | first-500 mean \\|E\\| (deg) | env steps | wall s |",
        c = controller.to_uppercase(),
        two = if with_2000 { "2000 Hz PID | " } else { "" },
        two_imp = if with_2000 {
            "vs 2000 Hz PID (paper) | "
        } else {
            ""
        },
    );
    let cols = if with_2000 { 12 } else { 10 };
    let _ = writeln!(out, "|{}", "---|".repeat(cols));
    let lengths = lengths(runs);
    let rows_of = NamedCondition::TABLE1
        .into_iter()
        .flat_map(|c| lengths.iter().map(move |&n| (c, n)));
    for (c, steps) in rows_of {
        let sel: Vec<&Run> = select(runs, c, preset, controller, "faithful")
            .into_iter()
            .filter(|r| r.length_class() == steps)
            .collect();
        if sel.is_empty() {
            continue;
        }
        let b1 = baseline(rows, c, controller, 1000);
        let b2 = baseline(rows, c, "pid", 2000);
        let best: Vec<f64> = sel
            .iter()
            .filter_map(|r| r.summary.best_avg_reward)
            .collect();
        let imp = |b: Option<f64>| -> Vec<f64> {
            b.map_or(Vec::new(), |b| {
                best.iter().filter_map(|&x| improvement(x, b)).collect()
            })
        };
        let paper = paper_improvement(c, controller);
        let steps: Vec<String> = sel
            .iter()
            .map(|r| {
                r.summary
                    .steps_to_paper_target
                    .map_or("never".into(), |s| s.to_string())
            })
            .collect();
        let eval: Vec<f64> = sel
            .iter()
            .filter_map(|r| r.summary.eval_avg_reward)
            .collect();
        let dmg: u64 = sel.iter().map(|r| r.summary.damage_events).sum();
        let f500: Vec<f64> = sel
            .iter()
            .filter_map(|r| r.summary.first500_mean_abs_error_deg)
            .collect();
        let env = sel[0].summary.env_steps;
        let wall: Vec<f64> = sel.iter().map(|r| r.summary.wall_seconds).collect();
        let mut line = format!(
            "| {} | {} | ",
            c,
            b1.map_or("–".into(), |b| format!("{b:.4}"))
        );
        if with_2000 {
            line += &format!("{} | ", b2.map_or("–".into(), |b| format!("{b:.4}")));
        }
        line += &format!(
            "{} | {} ({:.2} %) | ",
            fmt_stats(&best, 4, false),
            fmt_stats(&imp(b1), 0, true),
            paper.map_or(f64::NAN, |p| p.0)
        );
        if with_2000 {
            line += &format!(
                "{} ({:.2} %) | ",
                fmt_stats(&imp(b2), 0, true),
                paper.and_then(|p| p.1).unwrap_or(f64::NAN)
            );
        }
        line += &format!(
            "{} | {} | {} | {} | {} | {} | {} |",
            steps.join(", "),
            fmt_stats(&eval, 4, false),
            dmg,
            sel.iter()
                .map(|r| r.overrides.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            fmt_stats(&f500, 1, false),
            env,
            fmt_stats(&wall, 0, false)
        );
        let _ = writeln!(out, "{line}");
    }
}

pub fn render(runs: &[Run], rows: &[Row], aborted: &[super::collect::Aborted]) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# concerto results\n");
    let _ = writeln!(
        out,
        "Generated by `concerto report` from {} run directories. Average rewards are the paper's cost \
         (mean of r = ¼Σ|E_i| in rad; lower is better); \"best\" is the best 2000-step running average \
         (eq 99) during online training; improvement = 1 − best/baseline. Baselines: `concerto baseline`.\n\n\
         Every run is one `concerto train` command; `scripts/results.sh` holds the whole matrix (run \
         directory = `<preset>-<controller>[-nocomposer|-guarded|-mlp]-<condition>-s<seed>[-<steps>]`, e.g. `concerto train \
         --condition 40hz-standard --seed 0 --steps 450000 --out runs/default-pid-40hz-standard-s0`), and \
         `concerto report --runs runs --out docs/results.md --plots docs/img` regenerates this file. Wall \
         seconds were measured with other jobs sharing the machine's 2 cores.\n",
        runs.len()
    );
    for preset in ["default", "paper"] {
        if runs.iter().any(|r| {
            r.preset == preset
                && r.controller == "pid"
                && r.composer == "faithful"
                && r.preset_actor()
        }) {
            let _ = writeln!(
                out,
                "## Table 3: 1000 Hz PID+RL, `{preset}` preset ({} actor)\n",
                super::collect::preset_actor(preset)
            );
            improvement_table(&mut out, runs, rows, preset, "pid");
            out.push('\n');
        }
    }
    if runs
        .iter()
        .any(|r| r.preset == "default" && (r.controller == "pi" || r.controller == "pd"))
    {
        let _ = writeln!(
            out,
            "## Table 4: PI and PD interleaved with RL, `default` preset\n"
        );
        for c in ["pi", "pd"] {
            let _ = writeln!(out, "### {}\n", c.to_uppercase());
            improvement_table(&mut out, runs, rows, "default", c);
            out.push('\n');
        }
    }
    if runs.iter().any(|r| r.controller == "none") {
        let _ = writeln!(
            out,
            "## §4.2: pure SAC, no interleaving (`--controller none`)\n"
        );
        pure_sac_table(&mut out, runs);
        out.push('\n');
    }
    if runs.iter().any(|r| r.composer != "faithful") {
        let _ = writeln!(
            out,
            "## §4.4: composer ablation (PID interleaved; `faithful` = Algorithm 2 as printed, `guarded` = plus the drawdown guard, `off` = `--no-composer`)\n"
        );
        ablation_table(&mut out, runs);
        out.push('\n');
    }
    if runs.iter().any(|r| !r.preset_actor()) {
        let _ = writeln!(
            out,
            "## Actors: the Concerto actor (the default) against `--actor mlp` (`default` preset, PID, faithful composer)\n"
        );
        actor_table(&mut out, runs);
        out.push('\n');
    }
    if !aborted.is_empty() {
        let _ = writeln!(
            out,
            "## Runs that stopped with an error
"
        );
        let _ = writeln!(
            out,
            "| run | last env step | running average there | α there | error |"
        );
        let _ = writeln!(out, "|---|---|---|---|---|");
        for a in aborted {
            let _ = writeln!(
                out,
                "| {} | {} | {:.4} | {:.3e} | {} |",
                a.name,
                a.last_step,
                a.last_avg,
                a.last_alpha,
                a.error.replace('|', "/")
            );
        }
        out.push('\n');
    }
    out
}
