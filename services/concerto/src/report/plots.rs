//! PNG figures: per condition, the running average reward (eq 99) of every run against env steps,
//! with the PID baselines and the paper's PID+RL value as horizontal lines.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use concerto_plant::NamedCondition;
use plotters::prelude::*;

use super::collect::Run;
use crate::baseline::Row;

pub struct Figure {
    pub caption: String,
    pub path: PathBuf,
}

pub fn register_font(font: &Path) -> Result<()> {
    let bytes = std::fs::read(font).with_context(|| {
        format!(
            "cannot read font {} (install fonts-dejavu-core or pass --font)",
            font.display()
        )
    })?;
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
        .map_err(|_| anyhow::anyhow!("{} is not a usable TTF font", font.display()))?;
    Ok(())
}

fn label(r: &Run) -> String {
    format!(
        "{} {} composer {}{} seed {}",
        r.preset,
        r.controller.to_uppercase(),
        r.composer,
        if r.preset_actor() {
            String::new()
        } else {
            format!(" {} actor", r.actor)
        },
        r.summary.seed
    )
}

const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

fn condition_figure(
    runs: &[&Run],
    rows: &[Row],
    c: NamedCondition,
    path: &Path,
    title: &str,
) -> Result<()> {
    let xmax = runs
        .iter()
        .flat_map(|r| r.curve.last().map(|p| p.0))
        .max()
        .unwrap_or(1)
        .max(1);
    let ys = runs
        .iter()
        .flat_map(|r| r.curve.iter().map(|p| p.1))
        .filter(|y| y.is_finite() && *y > 0.0);
    let (mut ymin, mut ymax) = ys.fold((f64::INFINITY, 0.0f64), |(a, b), y| (a.min(y), b.max(y)));
    let base = |ctrl: &str, rate: u32| {
        rows.iter()
            .find(|r| {
                r.condition == c.as_str() && r.controller.as_str() == ctrl && r.rate_hz == rate
            })
            .and_then(|r| r.avg_reward)
    };
    let lines: Vec<(String, f64)> = [
        ("1000 Hz PID".to_string(), base("pid", 1000)),
        ("2000 Hz PID".to_string(), base("pid", 2000)),
        (
            "paper PID+RL".to_string(),
            concerto_experiment::paper::pid_rl_value(c),
        ),
    ]
    .into_iter()
    .filter_map(|(n, v)| v.map(|v| (n, v)))
    .collect();
    for (_, v) in &lines {
        ymin = ymin.min(*v);
        ymax = ymax.max(*v);
    }
    if !ymin.is_finite() {
        ymin = 1e-3;
    }
    let root = BitMapBackend::new(path, (960, 540)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0u64..xmax, (ymin * 0.8..ymax * 1.25).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("env steps (0.5 ms)")
        .y_desc("running average cost, rad (lower is better)")
        .y_label_formatter(&|v| format!("{v:.3}"))
        .draw()?;
    for (i, r) in runs.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        chart
            .draw_series(LineSeries::new(
                r.curve
                    .iter()
                    .filter(|p| p.1.is_finite() && p.1 > 0.0)
                    .cloned(),
                color.stroke_width(2),
            ))?
            .label(label(r))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    for (i, (name, v)) in lines.iter().enumerate() {
        let shade = [
            RGBColor(200, 0, 0),
            RGBColor(120, 120, 120),
            RGBColor(0, 0, 0),
        ][i % 3];
        let style = ShapeStyle::from(&shade).stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(
                vec![(0, *v), (xmax, *v)],
                8,
                5,
                style,
            ))?
            .label(format!("{name} {v:.4}"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

pub fn render(runs: &[Run], rows: &[Row], dir: &Path, font: &Path) -> Result<Vec<Figure>> {
    register_font(font)?;
    let mut out = Vec::new();
    for c in NamedCondition::TABLE1 {
        let of = |f: &dyn Fn(&Run) -> bool| -> Vec<&Run> {
            runs.iter()
                .filter(|r| r.summary.condition == c.as_str() && f(r))
                .collect()
        };
        let groups: [(&str, &str, Vec<&Run>); 2] = [
            (
                "training",
                "PID+RL training curves (default preset, all seeds)",
                of(&|r| {
                    r.preset == "default"
                        && r.controller == "pid"
                        && r.composer == "faithful"
                        && r.preset_actor()
                }),
            ),
            (
                "ablation",
                "composer ablation, both presets (seed 0)",
                of(&|r| r.controller == "pid" && r.summary.seed == 0 && r.preset_actor()),
            ),
        ];
        for (kind, what, mut sel) in groups {
            // One run length per figure: the longest (shorter runs of the same kind overlap it).
            let longest = sel.iter().map(|r| r.length_class()).max().unwrap_or(0);
            sel.retain(|r| r.length_class() == longest);
            if sel.is_empty() {
                continue;
            }
            let path = dir.join(format!("{kind}-{c}.png"));
            let caption = format!("{c}: {what}");
            condition_figure(&sel, rows, c, &path, &caption)?;
            out.push(Figure { caption, path });
        }
    }
    Ok(out)
}
