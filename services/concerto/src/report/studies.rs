//! The report's study tables: the composer ablation, Concerto actor against MLP, and pure SAC's
//! early failures (docs/results.md).

use std::fmt::Write;

use concerto_plant::NamedCondition;

use super::collect::Run;
use super::tables::{fmt_stats, lengths, select};

pub(super) fn ablation_table(out: &mut String, runs: &[Run]) {
    let _ = writeln!(
        out,
        "| condition | env steps | preset | composer | best avg reward | final avg reward | drawdown (final/best − 1) | damage events | skipped updates | seeds |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|---|---|");
    let mut lengths = lengths(runs);
    lengths.reverse();
    for c in NamedCondition::TABLE1 {
        for &steps in &lengths {
            for preset in ["default", "paper"] {
                for composer in ["faithful", "guarded", "off"] {
                    let sel: Vec<&Run> = select(runs, c, preset, "pid", composer)
                        .into_iter()
                        .filter(|r| r.length_class() == steps)
                        .collect();
                    if sel.is_empty() {
                        continue;
                    }
                    let of = |f: &dyn Fn(&Run) -> Option<f64>| -> Vec<f64> {
                        sel.iter().filter_map(|r| f(r)).collect()
                    };
                    let best = of(&|r| r.summary.best_avg_reward);
                    let fin = of(&|r| r.summary.final_avg_reward);
                    let dd = of(&|r| r.drawdown());
                    let seeds: Vec<String> =
                        sel.iter().map(|r| r.summary.seed.to_string()).collect();
                    let _ = writeln!(
                        out,
                        "| {c} | {steps} | {preset} | {composer} | {} | {} | {} | {} | {} | {} |",
                        fmt_stats(&best, 4, false),
                        fmt_stats(&fin, 4, false),
                        fmt_stats(&dd, 0, true),
                        sel.iter().map(|r| r.summary.damage_events).sum::<u64>(),
                        sel.iter().map(|r| r.skipped_updates).sum::<u64>(),
                        seeds.join(",")
                    );
                }
            }
        }
    }
}

/// The Concerto actor against `--actor mlp`, default preset, PID, faithful composer, same seeds.
pub(super) fn actor_table(out: &mut String, runs: &[Run]) {
    let _ = writeln!(
        out,
        "| condition | env steps | seed | MLP best | Concerto best | Concerto / MLP − 1 | MLP eval | Concerto eval |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|---|---|");
    let f4 = |v: Option<f64>| v.map_or("–".into(), |x| format!("{x:.4}"));
    for c in NamedCondition::TABLE1 {
        let of = |actor: &str| -> Vec<&Run> {
            runs.iter()
                .filter(|r| {
                    r.summary.condition == c.as_str()
                        && r.preset == "default"
                        && r.controller == "pid"
                        && r.composer == "faithful"
                        && r.actor == actor
                })
                .collect()
        };
        for con in of("concerto") {
            let Some(mlp) = of("mlp").into_iter().find(|m| {
                m.summary.seed == con.summary.seed && m.length_class() == con.length_class()
            }) else {
                continue;
            };
            let (a, b) = (mlp.summary.best_avg_reward, con.summary.best_avg_reward);
            let _ = writeln!(
                out,
                "| {c} | {} | {} | {} | {} | {} | {} | {} |",
                con.summary.env_steps,
                con.summary.seed,
                f4(a),
                f4(b),
                match (a, b) {
                    (Some(a), Some(b)) => format!("{:+.1} %", 100.0 * (b / a - 1.0)),
                    _ => "–".into(),
                },
                f4(mlp.summary.eval_avg_reward),
                f4(con.summary.eval_avg_reward),
            );
        }
    }
}

pub(super) fn pure_sac_table(out: &mut String, runs: &[Run]) {
    let _ = writeln!(
        out,
        "| condition | env steps | first 90° event (env step) | terminations | first-500 mean \\|E\\| (deg) | best avg reward |"
    );
    let _ = writeln!(out, "|---|---|---|---|---|---|");
    for r in runs.iter().filter(|r| r.controller == "none") {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} |",
            r.summary.condition,
            r.summary.env_steps,
            r.first_termination.map_or("none".into(), |s| s.to_string()),
            r.summary.terminations,
            r.summary
                .first500_mean_abs_error_deg
                .map_or("–".into(), |v| format!("{v:.1}")),
            r.summary
                .best_avg_reward
                .map_or("–".into(), |v| format!("{v:.4}")),
        );
    }
}
