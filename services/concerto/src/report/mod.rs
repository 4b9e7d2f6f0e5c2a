//! `concerto report`: the paper's tables and figures from a directory of training runs — Table 3
//! (PID+RL against the PID baselines), Table 4 (PI/PD + RL), §4.2 (pure SAC), §4.4 (the composer
//! ablation) — as markdown, with PNG reward curves.

mod collect;
mod plots;
mod studies;
pub use plots::register_font;
mod tables;

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

#[derive(Args, Debug)]
pub struct ReportArgs {
    /// Directory whose subdirectories are `concerto train --out` run directories, or a learner's
    /// `--data` directory (its finished experiments: a farm's results).
    #[arg(long, default_value = "runs")]
    pub runs: PathBuf,
    /// Write the markdown here (default: stdout).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write PNG figures into this directory.
    #[arg(long)]
    pub plots: Option<PathBuf>,
    /// TTF font for the figures' text.
    #[arg(
        long,
        default_value = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf"
    )]
    pub font: PathBuf,
}

pub fn run(a: ReportArgs) -> Result<()> {
    let runs = collect::collect(&a.runs)?;
    anyhow::ensure!(
        !runs.is_empty(),
        "no run directories with summary.json under {}",
        a.runs.display()
    );
    let baselines = crate::baseline::rows(&concerto_plant::PlantParams::default(), 4000)?;
    let aborted = collect::aborted(&a.runs)?;
    let mut md = tables::render(&runs, &baselines, &aborted);
    if let Some(dir) = &a.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let figs = plots::render(&runs, &baselines, dir, &a.font)?;
        md.push_str("\n## Figures\n\n");
        // Links relative to the markdown file, so docs/results.md shows docs/img/*.png.
        let base = a
            .out
            .as_ref()
            .and_then(|p| p.parent())
            .map(|p| p.to_path_buf())
            .unwrap_or_default();
        for f in figs {
            let link = f.path.strip_prefix(&base).unwrap_or(&f.path);
            md.push_str(&format!("![{}]({})\n\n", f.caption, link.display()));
        }
    }
    match &a.out {
        Some(p) => {
            std::fs::write(p, md).with_context(|| format!("cannot write {}", p.display()))?
        }
        None => print!("{md}"),
    }
    Ok(())
}
