//! `concerto policy ...`: read a run's policy store — the lineage of every version, one version's
//! metadata, its actor as ONNX or safetensors for use outside concerto (`export.rs`), and the
//! actions it gives for given observations, the reference any other implementation is checked
//! against (`act.rs`).

mod act;
mod evaluate;
mod evaluate_plot;
mod evaluate_table;
mod export;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use concerto_learner::Lineage;
use concerto_sac::{ActorSpec, Policy};
use concerto_store::PolicyStore;

#[derive(Subcommand, Debug)]
pub enum PolicyCommand {
    /// List every published version with its lineage.
    Log(LogArgs),
    /// Print one version's metadata.
    Show(ShowArgs),
    /// Write one version's actor to an ONNX model or a safetensors file (docs/bench-host.md).
    Export(export::ExportArgs),
    /// Print the actions one version gives for each observation row of a CSV file.
    Act(act::ActArgs),
    /// Score one version on benches drawn from a realism distribution, beside the PID baselines.
    Evaluate(evaluate::EvaluateArgs),
}

#[derive(Args, Debug)]
pub struct LogArgs {
    /// A run directory (with policies/ inside) or a policy store directory.
    pub dir: PathBuf,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct ShowArgs {
    pub dir: PathBuf,
    pub version: u64,
    #[arg(long)]
    pub json: bool,
}

/// Open the store of a run directory (`DIR/policies`) or a store directory itself, never creating one.
pub fn open_store(dir: &Path) -> Result<PolicyStore> {
    let candidate = dir.join("policies");
    let path = if candidate.join("db").exists() || candidate.join("conf").exists() {
        candidate
    } else {
        dir.to_path_buf()
    };
    if !path.join("conf").exists() && !path.join("db").exists() {
        bail!(
            "{} is not a concerto run or policy store (no policies/ inside)",
            dir.display()
        );
    }
    match PolicyStore::open(&path) {
        Ok(s) => Ok(s),
        Err(e) if e.is_locked() => bail!(
            "{}: its policy store is open in a running process, most likely the learner serving \
             this experiment (the store admits one process at a time). Stop that process, or copy \
             the directory while it is stopped and pass the copy; a running learner serves its \
             policies over gRPC (GetPolicy, ONNX)",
            dir.display()
        ),
        Err(e) => Err(e.into()),
    }
}

/// One stored version of a store's actor: its number (0 asks for the latest), the policy and its lineage.
pub struct StoredPolicy {
    pub version: u64,
    /// The first version averaged into `policy` (= `version` for a single version).
    pub first_version: u64,
    pub policy: Policy,
    pub lineage: Option<Lineage>,
}

/// Loads version `version` (0 = the latest) of the actor stored under `dir`.
pub fn load_policy(dir: &Path, version: u64) -> Result<StoredPolicy> {
    load_policy_averaged(dir, version, 1)
}

/// The mean of the weights of the `average` versions ending at `version` (0 = the latest):
/// stochastic weight averaging over the last published actors, which smooths out the
/// version-to-version jitter of the final policy (docs/robustness.md). `average = 1` is the
/// version itself, bit for bit.
pub fn load_policy_averaged(dir: &Path, version: u64, average: u64) -> Result<StoredPolicy> {
    anyhow::ensure!(average >= 1, "--average must be at least 1 version");
    let store = open_store(dir)?;
    load_from_store(&store, &dir.display().to_string(), version, average)
}

/// [`load_policy_averaged`] on an open store (`name` says which in messages): a running learner
/// reads its own experiments' stores so.
pub fn load_from_store(
    store: &PolicyStore,
    name: &str,
    version: u64,
    average: u64,
) -> Result<StoredPolicy> {
    anyhow::ensure!(average >= 1, "--average must be at least 1 version");
    let version = if version == 0 {
        store
            .latest()?
            .with_context(|| format!("{name} has no published policy yet"))?
    } else {
        version
    };
    anyhow::ensure!(
        average <= version,
        "--average {average} reaches before version 1 (the average ends at version {version})"
    );
    let first_version = version + 1 - average;
    let load = |v: u64| {
        store
            .weights(v)?
            .with_context(|| format!("no version {v} in {name}"))
    };
    let w = if average == 1 {
        load(version)?
    } else {
        let mut sum: Vec<f64> = Vec::new();
        for v in first_version..=version {
            let w = load(v)?;
            if sum.is_empty() {
                sum = vec![0.0; w.len()];
            }
            anyhow::ensure!(
                w.len() == sum.len(),
                "version {v} in {name} has {} weights, version {first_version} {}: not one network",
                w.len(),
                sum.len()
            );
            for (s, x) in sum.iter_mut().zip(&w) {
                *s += f64::from(*x);
            }
        }
        sum.iter().map(|s| (s / average as f64) as f32).collect()
    };
    let spec: ActorSpec = store.info("actor_spec")?.with_context(|| {
        format!("{name} records no actor_spec (written by concerto train and the learner)")
    })?;
    let policy =
        Policy::from_weights(&spec, &w).with_context(|| format!("version {version} in {name}"))?;
    Ok(StoredPolicy {
        version,
        first_version,
        policy,
        lineage: store.meta(version)?,
    })
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.5}"))
}

pub fn run(c: PolicyCommand) -> Result<()> {
    match c {
        PolicyCommand::Log(a) => {
            let store = open_store(&a.dir)?;
            let all: Vec<Lineage> = store.list()?;
            if a.json {
                println!("{}", serde_json::to_string_pretty(&all)?);
                return Ok(());
            }
            println!(
                "{:>7} {:>9} {:<22} {:>9} {:>10} {:>10} {:>9}",
                "version", "parents", "branch", "V_curr", "slope", "intercept", "step"
            );
            for l in &all {
                let parents = l
                    .parents
                    .iter()
                    .map(u64::to_string)
                    .collect::<Vec<_>>()
                    .join(",");
                println!(
                    "{:>7} {:>9} {:<22} {:>9} {:>10} {:>10} {:>9}",
                    l.version,
                    if parents.is_empty() {
                        "-".into()
                    } else {
                        parents
                    },
                    l.branch,
                    opt(l.v_curr),
                    l.slope.map_or("-".into(), |x| format!("{x:.2e}")),
                    opt(l.intercept),
                    l.learner_updates
                );
                if let Some(f) = &l.from {
                    println!("{:>7} starts from {f}", "");
                }
            }
            Ok(())
        }
        PolicyCommand::Show(a) => {
            let store = open_store(&a.dir)?;
            let l: Lineage = store
                .meta(a.version)?
                .with_context(|| format!("no version {} in {}", a.version, a.dir.display()))?;
            let n = store.weights(a.version)?.map_or(0, |w| w.len());
            if a.json {
                let mut v = serde_json::to_value(&l)?;
                v["weights"] = serde_json::json!(n);
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!(
                    "version {}\nparents {:?}\nbranch {}\nV_curr {}\nslope {}\nintercept {}\nC_sca {}\nlearner updates {}\ntransitions {}\nweights {n} f32",
                    l.version,
                    l.parents,
                    l.branch,
                    opt(l.v_curr),
                    opt(l.slope),
                    opt(l.intercept),
                    opt(l.c_sca),
                    l.learner_updates,
                    l.transitions
                );
                if let Some(f) = &l.from {
                    println!("from {f}");
                }
            }
            Ok(())
        }
        PolicyCommand::Export(a) => export::run(a),
        PolicyCommand::Act(a) => act::run(a),
        PolicyCommand::Evaluate(a) => evaluate::run(a),
    }
}
