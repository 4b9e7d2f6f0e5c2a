//! `concerto policy ...`: read a run's policy store — the lineage of every version, one version's
//! metadata, and its weights as safetensors for use outside concerto.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use concerto_learner::Lineage;
use concerto_sac::ActorSpec;
use concerto_store::PolicyStore;
use safetensors::tensor::{Dtype, TensorView};

#[derive(Subcommand, Debug)]
pub enum PolicyCommand {
    /// List every published version with its lineage.
    Log(LogArgs),
    /// Print one version's metadata.
    Show(ShowArgs),
    /// Write one version's weights to a safetensors file.
    Export(ExportArgs),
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

#[derive(Args, Debug)]
pub struct ExportArgs {
    pub dir: PathBuf,
    pub version: u64,
    pub file: PathBuf,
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
    Ok(PolicyStore::open(&path)?)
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
            }
            Ok(())
        }
        PolicyCommand::Export(a) => {
            let store = open_store(&a.dir)?;
            let w = store
                .weights(a.version)?
                .with_context(|| format!("no version {} in {}", a.version, a.dir.display()))?;
            let l: Option<Lineage> = store.meta(a.version)?;
            let spec: Option<ActorSpec> = store.info("actor_spec")?;
            let bytes: Vec<u8> = w.iter().flat_map(|v| v.to_le_bytes()).collect();
            let view = TensorView::new(Dtype::F32, vec![w.len()], &bytes)
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let mut info = HashMap::new();
            info.insert(
                "format".to_string(),
                "concerto flat actor weights (order: concerto-sac spec.rs)".to_string(),
            );
            if let Some(spec) = spec {
                info.insert("actor_spec".to_string(), serde_json::to_string(&spec)?);
            }
            if let Some(l) = l {
                info.insert("lineage".to_string(), serde_json::to_string(&l)?);
            }
            safetensors::serialize_to_file([("actor", view)], &Some(info), &a.file)
                .map_err(|e| anyhow::anyhow!("{}: {e:?}", a.file.display()))?;
            println!(
                "wrote version {} ({} weights) to {}",
                a.version,
                w.len(),
                a.file.display()
            );
            Ok(())
        }
    }
}
