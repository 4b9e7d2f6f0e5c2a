//! `policy evaluate`'s table on the terminal: one row per bench, then the summary lines.

use concerto_control::EpisodeSummary;
use concerto_experiment::BenchScore;

use super::evaluate::EvaluationSummary;

fn cost(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.5}"))
}

/// An episode's cost, or why it has none.
fn scored(e: &EpisodeSummary) -> String {
    if e.terminated {
        "damaged".into()
    } else {
        cost(e.avg_reward)
    }
}

pub(super) fn print_table(scores: &[BenchScore], s: &EvaluationSummary) {
    println!(
        "{:>5} {:>9} {:>5} {:>7} {:>10} {:>10} {:>10} {:>8} {:>8} {:>8}",
        "bench",
        "noise°",
        "delay",
        "limit",
        "policy",
        "PID 1000",
        "PID 2000",
        "vs 1000",
        "true",
        "peak|E|°"
    );
    for b in scores {
        println!(
            "{:>5} {:>9.3} {:>5} {:>7} {:>10} {:>10} {:>10} {:>8} {:>8} {:>8.1}",
            b.index,
            b.realism.angle_noise_deg,
            b.realism.actuation_delay_steps,
            b.realism
                .torque_limit
                .map_or("-".into(), |l| format!("{l:.3}")),
            scored(&b.policy),
            scored(&b.pid_1000hz),
            scored(&b.pid_2000hz),
            b.improvement_pct()
                .map_or("-".into(), |p| format!("{p:.1}%")),
            b.true_improvement_pct()
                .map_or("-".into(), |p| format!("{p:.1}%")),
            b.policy.peak_abs_error_deg
        );
    }
    let worst = scores.iter().min_by(|a, b| {
        let key = |s: &BenchScore| s.improvement_pct().unwrap_or(f64::INFINITY);
        key(a).total_cmp(&key(b))
    });
    if let Some(w) = worst.filter(|w| !w.factors.is_empty()) {
        let f: Vec<String> = w
            .factors
            .iter()
            .map(|(name, x)| format!("{name} ×{x:.3}"))
            .collect();
        println!("worst bench {}: {}", w.index, f.join(", "));
    }
    let pct = |v: Option<f64>| v.map_or("-".into(), |p| format!("{p:.1} %"));
    println!(
        "{} on {} benches (seed {}): improvement over the 1000 Hz PID median {}, worst {} (on {} benches; the PID alone damaged {}); over the 2000 Hz PID median {}, worst {}; median cost policy {} / PID 1000 {} / PID 2000 {}; damage events {}; peak |E| {:.1}°",
        if s.first_version == s.version {
            format!("version {}", s.version)
        } else {
            format!("the mean of versions {}..={}", s.first_version, s.version)
        },
        s.benches,
        s.seed,
        pct(s.median_improvement_pct),
        pct(s.worst_improvement_pct),
        s.scored_benches,
        s.pid_1000hz_damage_events,
        pct(s.median_improvement_vs_2000hz_pct),
        pct(s.worst_improvement_vs_2000hz_pct),
        cost(s.median_cost[0]),
        cost(s.median_cost[1]),
        cost(s.median_cost[2]),
        s.damage_events,
        s.peak_abs_error_deg
    );
    println!(
        "on the wings' true angles (without the sensor noise): improvement over the 1000 Hz PID median {}, worst {}; median cost policy {} / PID 1000 {}",
        pct(s.median_true_improvement_pct),
        pct(s.worst_true_improvement_pct),
        cost(s.median_true_cost[0]),
        cost(s.median_true_cost[1]),
    );
    if let Some(c) = s.median_cost_pid_1000hz_filtered {
        println!(
            "the 1000 Hz PID alone with this run's partner derivative filter: median cost {}",
            cost(Some(c))
        );
    }
}
