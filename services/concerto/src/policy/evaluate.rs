//! `concerto policy evaluate DIR [VERSION] --realism FILE --benches N --seed S`: a stored policy on
//! N benches drawn from a realism distribution, beside the 1000 Hz and 2000 Hz PID on the same
//! benches (docs/robustness.md): a table, `--json`, and a PNG of the cost distribution per controller.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use concerto_experiment::{BenchScore, Limits, RunSpec, parse_benches, score_on_benches};
use concerto_plant::BenchDistribution;
use serde::Serialize;

use super::evaluate_plot::plot;
use super::evaluate_table::print_table;
use super::load_policy_averaged;

#[derive(Args, Debug)]
pub struct EvaluateArgs {
    /// A run directory or a learner's experiment directory (with experiment.json and policies/).
    pub dir: PathBuf,
    /// The version (0 = the latest).
    #[arg(default_value_t = 0)]
    pub version: u64,
    /// Score the mean of the weights of this many versions ending at VERSION (stochastic weight
    /// averaging, docs/robustness.md); 1 = the version itself.
    #[arg(long, default_value_t = 1)]
    pub average: u64,
    /// TOML distribution of benches (docs/robustness.md); without it, the one ideal bench.
    #[arg(long)]
    pub realism: Option<PathBuf>,
    /// Benches to draw.
    #[arg(long, default_value_t = 32)]
    pub benches: u64,
    /// Seed of the draws (a training run's workers draw under the experiment's seed; evaluate under
    /// another one for benches the policy never saw).
    #[arg(long, default_value_t = 1000)]
    pub seed: u64,
    /// Steps per episode; scored over steps 1000..N as Table 3.
    #[arg(long, default_value_t = 4000)]
    pub steps: u64,
    /// Print JSON (every bench and the summary) instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write a PNG of the cost on every bench per controller.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// TTF font for the figure's text.
    #[arg(
        long,
        default_value = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"
    )]
    pub font: PathBuf,
}

/// Median and worst over the benches.
#[derive(Debug, Serialize)]
pub(super) struct EvaluationSummary {
    pub(super) version: u64,
    /// The first version averaged into the scored actor (= `version` without `--average`).
    pub(super) first_version: u64,
    pub(super) benches: u64,
    pub(super) seed: u64,
    /// Over the `scored_benches` where both the policy and the 1000 Hz PID have a score.
    pub(super) median_improvement_pct: Option<f64>,
    pub(super) worst_improvement_pct: Option<f64>,
    pub(super) scored_benches: u64,
    /// Benches the 1000 Hz PID alone damages (passes 90°): no improvement is stated there.
    pub(super) pid_1000hz_damage_events: u64,
    /// Over the 2000 Hz PID (Table 3's second comparison), on the benches where both score.
    pub(super) median_improvement_vs_2000hz_pct: Option<f64>,
    pub(super) worst_improvement_vs_2000hz_pct: Option<f64>,
    pub(super) median_cost: [Option<f64>; 3],
    /// The improvement over the 1000 Hz PID on the wings' true angles rather than the measured
    /// ones (the same benches; equal to the above without sensor noise): median and worst.
    pub(super) median_true_improvement_pct: Option<f64>,
    pub(super) worst_true_improvement_pct: Option<f64>,
    /// Median true-angle cost of the policy and the 1000 Hz PID.
    pub(super) median_true_cost: [Option<f64>; 2],
    /// The median cost of the 1000 Hz PID alone with the run's partner derivative filter, when
    /// the run has one (the improvement stays against the plain PID).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(super) median_cost_pid_1000hz_filtered: Option<f64>,
    pub(super) damage_events: u64,
    pub(super) peak_abs_error_deg: f64,
}

pub(super) fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

fn summarise(
    version: u64,
    first_version: u64,
    seed: u64,
    scores: &[BenchScore],
) -> EvaluationSummary {
    let imp: Vec<f64> = scores
        .iter()
        .filter_map(BenchScore::improvement_pct)
        .collect();
    let imp2000: Vec<f64> = scores
        .iter()
        .filter_map(BenchScore::improvement_vs_2000hz_pct)
        .collect();
    let imp_true: Vec<f64> = scores
        .iter()
        .filter_map(BenchScore::true_improvement_pct)
        .collect();
    let costs = |f: fn(&BenchScore) -> Option<f64>| median(scores.iter().filter_map(f).collect());
    EvaluationSummary {
        version,
        first_version,
        benches: scores.len() as u64,
        seed,
        median_improvement_pct: median(imp.clone()),
        worst_improvement_pct: imp.iter().copied().reduce(f64::min),
        scored_benches: imp.len() as u64,
        pid_1000hz_damage_events: scores.iter().filter(|s| s.pid_1000hz_damaged()).count() as u64,
        median_improvement_vs_2000hz_pct: median(imp2000.clone()),
        worst_improvement_vs_2000hz_pct: imp2000.iter().copied().reduce(f64::min),
        median_cost: [
            costs(|s| s.policy.avg_reward),
            costs(|s| s.pid_1000hz.avg_reward),
            costs(|s| s.pid_2000hz.avg_reward),
        ],
        median_true_improvement_pct: median(imp_true.clone()),
        worst_true_improvement_pct: imp_true.iter().copied().reduce(f64::min),
        median_true_cost: [
            costs(|s| s.policy.avg_true_cost),
            costs(|s| s.pid_1000hz.avg_true_cost),
        ],
        median_cost_pid_1000hz_filtered: costs(|s| {
            s.pid_1000hz_filtered.as_ref().and_then(|p| p.avg_reward)
        }),
        damage_events: scores.iter().filter(|s| s.policy.terminated).count() as u64,
        peak_abs_error_deg: scores
            .iter()
            .map(|s| s.policy.peak_abs_error_deg)
            .fold(0.0, f64::max),
    }
}

pub fn run(a: EvaluateArgs) -> Result<()> {
    let stored = load_policy_averaged(&a.dir, a.version, a.average)?;
    let spec_path = a.dir.join("experiment.json");
    let spec: RunSpec = serde_json::from_slice(
        &std::fs::read(&spec_path)
            .with_context(|| format!("cannot read {}", spec_path.display()))?,
    )
    .with_context(|| format!("{} is not an experiment spec", spec_path.display()))?;
    let run = spec.resolve(&Limits::default())?;
    let dist = match &a.realism {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            parse_benches(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?
        }
        None => BenchDistribution::default(),
    };
    anyhow::ensure!(a.benches >= 1, "--benches must be at least 1");
    let scores = {
        let _span = tracing::info_span!("evaluate", benches = a.benches, seed = a.seed).entered();
        score_on_benches(&stored.policy, &run, &dist, a.seed, a.benches, a.steps)?
    };
    let summary = summarise(stored.version, stored.first_version, a.seed, &scores);
    if let Some(p) = &a.plot {
        let versions = if stored.first_version == stored.version {
            format!("v{}", stored.version)
        } else {
            format!("mean of v{}..={}", stored.first_version, stored.version)
        };
        let title = format!(
            "{} {versions} on {} benches (seed {})",
            run.condition.name, a.benches, a.seed
        );
        plot(&scores, p, &a.font, &title)?;
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "summary": summary, "benches": scores })
            )?
        );
    } else {
        print_table(&scores, &summary);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(vec![]), None);
        assert_eq!(median(vec![3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), Some(2.5));
    }
}
