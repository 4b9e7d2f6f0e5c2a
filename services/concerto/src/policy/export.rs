//! `concerto policy export DIR VERSION FILE`: one version's actor as a standard ONNX model (what a
//! bench host in any language runs; concerto-onnx) or as safetensors (the flat weights and the spec).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use safetensors::tensor::{Dtype, TensorView};

use super::{StoredPolicy, load_policy_averaged};

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// A run directory, a learner's experiment directory (DATA/experiments/ID) or a policy store.
    pub dir: PathBuf,
    /// The version to export (0 = the latest).
    pub version: u64,
    /// The file to write; `.onnx` or `.safetensors` chooses the format unless --format does.
    pub file: PathBuf,
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// Export the mean of the weights of this many versions ending at VERSION (stochastic weight
    /// averaging, docs/robustness.md); 1 = the version itself.
    #[arg(long, default_value_t = 1)]
    pub average: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// The deterministic actor as an ONNX model (input `obs`, outputs `action`, `mean`, `log_std`).
    Onnx,
    /// The flat weights (one f32 tensor `actor`) with the actor spec and lineage as metadata.
    Safetensors,
}

fn format_of(file: &Path, chosen: Option<Format>) -> Result<Format> {
    if let Some(f) = chosen {
        return Ok(f);
    }
    match file.extension().and_then(|e| e.to_str()) {
        Some("onnx") => Ok(Format::Onnx),
        Some("safetensors") => Ok(Format::Safetensors),
        _ => bail!(
            "cannot tell the format of {} from its extension: name it .onnx or .safetensors, or pass --format onnx|safetensors",
            file.display()
        ),
    }
}

pub fn run(a: ExportArgs) -> Result<()> {
    let format = format_of(&a.file, a.format)?;
    let stored = load_policy_averaged(&a.dir, a.version, a.average)?;
    let bytes = match format {
        Format::Onnx => onnx_bytes(&stored)?,
        Format::Safetensors => safetensors_bytes(&stored)?,
    };
    std::fs::write(&a.file, &bytes)
        .with_context(|| format!("cannot write {}", a.file.display()))?;
    println!(
        "wrote {} ({} weights, {} bytes, {format:?}) to {}",
        versions(&stored),
        stored.policy.weights().len(),
        bytes.len(),
        a.file.display()
    );
    Ok(())
}

/// "version V", or "the mean of versions A..=V" for an averaged actor.
fn versions(s: &StoredPolicy) -> String {
    if s.first_version == s.version {
        format!("version {}", s.version)
    } else {
        format!("the mean of versions {}..={}", s.first_version, s.version)
    }
}

/// The ONNX model of a stored version; the same bytes the learner's `GetPolicy` serves in ONNX form
/// for a learner's experiment (its metadata adds the experiment id).
fn onnx_bytes(s: &StoredPolicy) -> Result<Vec<u8>> {
    let lineage = match &s.lineage {
        Some(l) => serde_json::to_string(l)?,
        None => String::new(),
    };
    let mut meta = vec![("version", s.version.to_string()), ("lineage", lineage)];
    if s.first_version != s.version {
        meta.push(("averaged_from_version", s.first_version.to_string()));
    }
    Ok(concerto_onnx::actor_model_bytes(
        s.policy.spec(),
        s.policy.weights(),
        &meta,
    )?)
}

fn safetensors_bytes(s: &StoredPolicy) -> Result<Vec<u8>> {
    let w = s.policy.weights();
    let view = TensorView::new(Dtype::F32, vec![w.len()], bytemuck::cast_slice(w))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut info = HashMap::new();
    info.insert(
        "format".to_string(),
        "concerto flat actor weights (order: concerto-policy spec.rs; docs/bench-host.md)"
            .to_string(),
    );
    info.insert(
        "actor_spec".to_string(),
        serde_json::to_string(s.policy.spec())?,
    );
    if let Some(l) = &s.lineage {
        info.insert("lineage".to_string(), serde_json::to_string(l)?);
    }
    if s.first_version != s.version {
        info.insert(
            "averaged_versions".to_string(),
            format!("{}..={}", s.first_version, s.version),
        );
    }
    safetensors::serialize([("actor", view)], &Some(info)).map_err(|e| anyhow::anyhow!("{e:?}"))
}
