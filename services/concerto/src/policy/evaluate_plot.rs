//! `policy evaluate --plot`: the policy's and the PID baselines' cost on every bench, one
//! column each, on a log axis with round tick labels.

use std::path::Path;

use anyhow::{Context, Result};
use concerto_control::EpisodeSummary;
use concerto_experiment::BenchScore;
use plotters::prelude::*;

use super::evaluate::median;

/// The 1-2-5 values of every decade inside `lo..=hi`: round tick labels on a log axis, where
/// plotters' own key points can land two labels on one spot and none on a narrow range.
fn one_two_five(lo: f64, hi: f64) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > lo) {
        return Vec::new();
    }
    let first = lo.log10().floor() as i32;
    let last = hi.log10().ceil() as i32;
    (first..=last)
        .flat_map(|d| [1.0, 2.0, 5.0].map(|m| m * 10f64.powi(d)))
        .filter(|v| (lo..=hi).contains(v))
        .collect()
}

/// A log axis' tick label with three significant digits: fixed decimals would print 0.0999 and
/// 0.1 alike.
fn three_significant(v: f64) -> String {
    if !(v.is_finite() && v > 0.0) {
        return format!("{v}");
    }
    let decimals = (2.0 - v.log10().floor()).max(0.0) as usize;
    format!("{v:.decimals$}")
}

/// Cost per bench (log scale) for each controller, one column of dots each, the median marked.
pub fn plot(scores: &[BenchScore], path: &Path, font: &Path, title: &str) -> Result<()> {
    crate::report::register_font(font)?;
    // A controller that damaged a bench has no cost there: its column says how many it lost.
    let column = |name: &str, pick: fn(&BenchScore) -> &EpisodeSummary, color| {
        let damaged = scores.iter().filter(|s| pick(s).terminated).count();
        let label = match damaged {
            0 => name.to_string(),
            n => format!("{name} ({n} damaged)"),
        };
        let costs: Vec<f64> = scores.iter().filter_map(|s| pick(s).avg_reward).collect();
        (label, costs, color)
    };
    let series: [(String, Vec<f64>, RGBColor); 3] = [
        column("policy", |s| &s.policy, RGBColor(31, 119, 180)),
        column("PID 1000 Hz", |s| &s.pid_1000hz, RGBColor(214, 39, 40)),
        column("PID 2000 Hz", |s| &s.pid_2000hz, RGBColor(255, 127, 14)),
    ];
    let all = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .filter(|v| *v > 0.0);
    let (lo, hi) = all.fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = if lo.is_finite() {
        (lo / 1.5, hi * 1.5)
    } else {
        (1e-4, 1.0)
    };
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(
            -0.5f64..2.5f64,
            (lo..hi).log_scale().with_key_points(one_two_five(lo, hi)),
        )?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(3)
        .x_label_formatter(&|x| {
            let i = x.round() as usize;
            series.get(i).map_or(String::new(), |s| s.0.clone())
        })
        .y_labels(12)
        .y_label_formatter(&|v| three_significant(*v))
        .y_desc("average cost over steps 1000..N (rad, lower is better)")
        .draw()?;
    for (i, (_, vals, color)) in series.iter().enumerate() {
        let n = vals.len().max(1) as f64;
        chart.draw_series(vals.iter().enumerate().map(|(j, v)| {
            // Spread the dots of one column so that equal costs stay visible.
            let x = i as f64 - 0.25 + 0.5 * (j as f64 + 0.5) / n;
            Circle::new((x, *v), 4, color.filled())
        }))?;
        if let Some(m) = median(vals.clone()) {
            chart.draw_series(LineSeries::new(
                [(i as f64 - 0.35, m), (i as f64 + 0.35, m)],
                BLACK.stroke_width(2),
            ))?;
        }
    }
    root.present()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_keep_three_significant_digits() {
        assert_eq!(three_significant(0.1), "0.100");
        assert_eq!(three_significant(0.0999), "0.0999");
        assert_eq!(three_significant(0.00342), "0.00342");
        assert_eq!(three_significant(12.5), "12.5");
        let ticks = one_two_five(0.004, 0.12);
        assert_eq!(ticks.len(), 5, "{ticks:?}");
        assert!((ticks[0] - 0.005).abs() < 1e-15 && (ticks[4] - 0.1).abs() < 1e-15);
        assert!(one_two_five(0.0, 1.0).is_empty());
    }
}
