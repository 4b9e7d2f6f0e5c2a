//! The embedded training loop: one experiment, or a matrix of them (`--seeds`, `--conditions`),
//! each with its benches and its [`Session`], stepped in lockstep in a fixed order so that one seed
//! gives one run, bit for bit. In every env step each experiment flies its bench and takes the
//! transition it made; then the owed updates of all of them run as one group update
//! (`train_together`: a leading experiment axis, each experiment's result exactly its solo
//! one); then each publishes. `--threads` splits the matrix into that many groups, one per
//! thread. A matrix writes one run directory per experiment, as separate runs would.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use concerto_experiment::{Limits, ResolvedRun, Session, Summary, train_together};
use concerto_plant::NamedCondition;
use indicatif::{ProgressBar, ProgressStyle};

use super::experiment::{Embedded, ROW_EVERY};
use crate::args::SpecArgs;

#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    pub spec: SpecArgs,
    /// Environment steps (0.5 ms each) per experiment, summed over its workers.
    #[arg(long, default_value_t = 450_000)]
    pub steps: u64,
    /// Rollout workers (benches) feeding each experiment's learner.
    #[arg(long, default_value_t = 1)]
    pub workers: u32,
    /// A matrix: these seeds (comma-separated) instead of --seed; one run directory each,
    /// OUT/<condition>-s<seed>.
    #[arg(long, value_delimiter = ',')]
    pub seeds: Option<Vec<u64>>,
    /// A matrix: these Table 1 conditions (comma-separated, or `all`) instead of --condition.
    #[arg(long, value_delimiter = ',')]
    pub conditions: Option<Vec<String>>,
    /// Threads the matrix is split over (each runs its share of the experiments as one group).
    /// Default: the available cores, at most one per experiment.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output directory (a matrix: the parent of its run directories).
    #[arg(long)]
    pub out: PathBuf,
    /// Print summary.json on stdout instead of one sentence (a matrix: a JSON array).
    #[arg(long)]
    pub json: bool,
}

fn parse_conditions(list: &[String]) -> Result<Vec<NamedCondition>> {
    let mut out = Vec::new();
    for name in list {
        if name == "all" {
            out.extend(NamedCondition::TABLE1);
            continue;
        }
        let c = NamedCondition::TABLE1
            .into_iter()
            .find(|c| c.as_str() == name)
            .with_context(|| {
                let names: Vec<&str> = NamedCondition::TABLE1.iter().map(|c| c.as_str()).collect();
                format!(
                    "--conditions: unknown condition {name:?}; expected `all` or some of {}",
                    names.join(", ")
                )
            })?;
        out.push(c);
    }
    Ok(out)
}

/// The experiments of the command: (resolved run, its run directory).
fn experiments(a: &TrainArgs) -> Result<Vec<(ResolvedRun, PathBuf)>> {
    let runs = matrix(a)?;
    for (run, _) in &runs {
        // The embedded run has no wall clock: its bench waits for the learner by construction.
        anyhow::ensure!(
            run.config.learner.pace == concerto_learner::Pace::Learner,
            "[learner] pace = \"realtime\" needs a bench on the wall clock: run it on `concerto learner` with `concerto worker --realtime` (docs/realtime.md); `concerto train` paces by the learner"
        );
    }
    Ok(runs)
}

fn matrix(a: &TrainArgs) -> Result<Vec<(ResolvedRun, PathBuf)>> {
    if a.seeds.is_none() && a.conditions.is_none() {
        return Ok(vec![(a.spec.resolve(&Limits::default())?, a.out.clone())]);
    }
    let seeds = a.seeds.clone().unwrap_or_else(|| vec![a.spec.seed]);
    let conditions = match &a.conditions {
        Some(list) => parse_conditions(list)?,
        None => vec![a.spec.condition.condition],
    };
    anyhow::ensure!(
        !seeds.is_empty() && !conditions.is_empty(),
        "the matrix is empty"
    );
    let mut out = Vec::new();
    for c in &conditions {
        for &seed in &seeds {
            let mut spec = a.spec.clone();
            spec.condition.condition = *c;
            spec.seed = seed;
            let dir = a.out.join(format!("{}-s{seed}", c.as_str()));
            anyhow::ensure!(
                !out.iter().any(|(_, d): &(ResolvedRun, PathBuf)| *d == dir),
                "{} appears twice in the matrix",
                dir.display()
            );
            out.push((spec.resolve(&Limits::default())?, dir));
        }
    }
    Ok(out)
}

/// Runs `group` in lockstep for `steps` env steps each; returns their summaries. `solo`: the
/// command's only experiment (the bar shows its figures).
fn lockstep(
    mut group: Vec<Embedded>,
    steps: u64,
    bar: &ProgressBar,
    solo: bool,
) -> Result<Vec<Summary>> {
    let start = Instant::now();
    let at = |x: &Embedded| x.out.display().to_string();
    for step in 0..steps {
        for x in group.iter_mut() {
            x.fly(step).with_context(|| at(x))?;
        }
        // Every transition is its own batch; the learners train after each.
        loop {
            let mut took = Vec::new();
            for (i, x) in group.iter_mut().enumerate() {
                if x.take_next().with_context(|| at(x))? {
                    took.push(i);
                }
            }
            if took.is_empty() {
                break;
            }
            let names: Vec<String> = took.iter().map(|&i| at(&group[i])).collect();
            let mut sessions: Vec<&mut Session> = group
                .iter_mut()
                .enumerate()
                .filter(|(i, _)| took.contains(i))
                .map(|(_, x)| x.session_mut())
                .collect();
            train_together(&mut sessions).with_context(|| names.join(", "))?;
            for &i in &took {
                let x = &mut group[i];
                x.finish_taken().with_context(|| at(x))?;
            }
        }
        for x in group.iter_mut() {
            x.maybe_row(step).with_context(|| at(x))?;
        }
        if (step + 1).is_multiple_of(ROW_EVERY) {
            bar.inc(ROW_EVERY * group.len() as u64);
        }
        if solo && ((step + 1).is_multiple_of(10 * ROW_EVERY) || step + 1 == steps) {
            let st = group[0].session().status();
            let agg = &st.aggregate;
            let secs = start.elapsed().as_secs_f64();
            bar.set_message(format!(
                "{:.0} steps/s  {:.0} upd/s  avg {:.4}  best {:.4}  term {}{}",
                (step + 1) as f64 / secs,
                st.updates as f64 / secs,
                agg.current_avg_reward.unwrap_or(f64::NAN),
                agg.best_avg_reward.unwrap_or(f64::NAN),
                agg.terminations,
                match st.skipped_updates {
                    0 => String::new(),
                    n => format!("  skipped {n}"),
                }
            ));
        }
    }
    let wall = start.elapsed().as_secs_f64();
    group.into_iter().map(|x| x.close(wall)).collect()
}

pub fn run(a: TrainArgs) -> Result<()> {
    anyhow::ensure!(a.workers >= 1, "--workers must be at least 1");
    let list = experiments(&a)?;
    let n = list.len();
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |p| p.get()))
        .clamp(1, n);
    let labels: Vec<(Option<f64>, PathBuf)> = list
        .iter()
        .map(|(run, dir)| (run.pid_1000hz_cost(), dir.clone()))
        .collect();
    let mut opened = Vec::with_capacity(n);
    for (run, dir) in list {
        opened.push(Embedded::open(run, &dir, a.workers)?);
    }
    // Experiment k goes to thread k mod threads: shares differ by at most one.
    let mut shares: Vec<Vec<Embedded>> = (0..threads).map(|_| Vec::new()).collect();
    for (k, x) in opened.into_iter().enumerate() {
        shares[k % threads].push(x);
    }
    let bar = ProgressBar::new(a.steps * n as u64);
    bar.set_style(ProgressStyle::with_template(if n == 1 {
        "{bar:30} {pos}/{len} env steps  {msg}"
    } else {
        "{bar:30} {pos}/{len} env steps of {msg} experiments  {elapsed_precise} (eta {eta})"
    })?);
    if n > 1 {
        bar.set_message(n.to_string());
    }
    let span = tracing::info_span!("train", experiments = n, threads, workers = a.workers);
    let _enter = span.enter();
    let results: Vec<Result<Vec<Summary>>> = std::thread::scope(|scope| {
        let handles: Vec<_> = shares
            .into_iter()
            .map(|share| {
                let bar = bar.clone();
                let span = span.clone();
                scope.spawn(move || {
                    let _enter = span.enter();
                    lockstep(share, a.steps, &bar, n == 1)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("a training thread panicked")))
            })
            .collect()
    });
    bar.finish();
    // Back into matrix order (thread t holds experiments t, t + threads, ...).
    let mut per_thread: Vec<std::vec::IntoIter<Summary>> = Vec::with_capacity(threads);
    for r in results {
        per_thread.push(r?.into_iter());
    }
    let mut summaries = Vec::with_capacity(n);
    for k in 0..n {
        summaries.push(
            per_thread[k % threads]
                .next()
                .context("a thread returned fewer summaries than it had experiments")?,
        );
    }
    let matrix = a.seeds.is_some() || a.conditions.is_some();
    if a.json && !matrix {
        println!("{}", serde_json::to_string_pretty(&summaries[0])?);
    } else if a.json {
        println!("{}", serde_json::to_string_pretty(&summaries)?);
    } else {
        for ((pid, dir), s) in labels.iter().zip(&summaries) {
            println!("{} Run directory: {}", s.sentence(*pid), dir.display());
        }
    }
    Ok(())
}
