//! Reading a warm start's source (docs/sim-to-bench.md): the actor a new experiment starts from,
//! out of a run or experiment directory's policy store (one version, or the mean of several), a
//! safetensors file written by `concerto policy export`, or (on a learner) the open store of one
//! of its experiments, `experiment:ID`. The shape check against the new
//! experiment is the core's (`Session::warm_start`); this only reads.

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use concerto_experiment::{WarmActor, WarmStart};
use concerto_learner::{Lineage, WarmSource};
use concerto_sac::ActorSpec;
use safetensors::tensor::{Dtype, SafeTensors};

use concerto_store::PolicyStore;

use crate::policy::{StoredPolicy, load_from_store, load_policy_averaged};

/// `SOURCE[@VERSION]` as the command line takes it: the version after the last `@` when it is a
/// number (0 or none: the latest).
pub fn parse_source(s: &str, average: u64) -> Result<WarmStart> {
    let (from, version) = match s.rsplit_once('@') {
        Some((f, v)) if !f.is_empty() && !v.is_empty() && v.bytes().all(|b| b.is_ascii_digit()) => {
            let version = v
                .parse()
                .with_context(|| format!("--from {s}: version `{v}` is not a version number"))?;
            (f.to_string(), version)
        }
        _ => (s.to_string(), 0),
    };
    Ok(WarmStart {
        source: from,
        version,
        average,
    })
}

/// Reads the actor `w` names from a store that is already open (`name` for messages): an
/// experiment of the same learner (`experiment:ID`).
pub fn read_store(store: &PolicyStore, name: &str, w: &WarmStart) -> Result<WarmActor> {
    let stored = load_from_store(store, name, w.version, w.average)
        .with_context(|| format!("warm start from {}", w.source))?;
    Ok(actor_of(w, stored))
}

fn actor_of(w: &WarmStart, stored: StoredPolicy) -> WarmActor {
    WarmActor {
        spec: stored.policy.spec().clone(),
        weights: stored.policy.weights().to_vec(),
        from: WarmSource {
            source: w.source.clone(),
            version: stored.version,
            average: w.average,
        },
    }
}

/// Reads the actor `w` names from this machine's disk: a run or experiment directory, or a file.
pub fn read(w: &WarmStart) -> Result<WarmActor> {
    ensure!(
        w.experiment().is_none(),
        "warm start from {}: an experiment of a learner is a source for `experiment create` on that learner; here, name its directory",
        w.source
    );
    let path = Path::new(&w.source);
    if path.is_file() {
        return read_file(w, path);
    }
    ensure!(
        path.is_dir(),
        "warm start from {}: no such run directory or file",
        w.source
    );
    let stored = load_policy_averaged(path, w.version, w.average)
        .with_context(|| format!("warm start from {}", w.source))?;
    Ok(actor_of(w, stored))
}

/// A `policy export` safetensors file: tensor `actor` (f32, the flat weights) and the actor spec
/// and lineage in its metadata. It holds one actor, averaged or not when it was exported.
fn read_file(w: &WarmStart, path: &Path) -> Result<WarmActor> {
    let what = || format!("warm start from {}", path.display());
    if path.extension().and_then(|e| e.to_str()) == Some("onnx") {
        bail!(
            "{}: an ONNX model is for hosts; start from its run directory, or export the version as .safetensors (concerto policy export DIR V FILE.safetensors)",
            what()
        );
    }
    ensure!(
        w.average == 1,
        "{}: a file holds one actor; average when exporting it (policy export --average K)",
        what()
    );
    let bytes = std::fs::read(path).with_context(what)?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| anyhow::anyhow!("{}: not a safetensors file: {e}", what()))?;
    let (_, header) = SafeTensors::read_metadata(&bytes)
        .map_err(|e| anyhow::anyhow!("{}: not a safetensors file: {e}", what()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let spec_json = meta.get("actor_spec").with_context(|| {
        format!(
            "{}: no actor_spec in its metadata (written by concerto policy export)",
            what()
        )
    })?;
    let spec: ActorSpec = serde_json::from_str(spec_json)
        .with_context(|| format!("{}: its actor_spec does not parse", what()))?;
    let t = st
        .tensor("actor")
        .map_err(|e| anyhow::anyhow!("{}: no tensor `actor`: {e}", what()))?;
    ensure!(
        t.dtype() == Dtype::F32,
        "{}: tensor `actor` is {:?}, not F32",
        what(),
        t.dtype()
    );
    // safetensors checked the length against the shape; the data may be unaligned.
    let weights: Vec<f32> = bytemuck::pod_collect_to_vec(t.data());
    ensure!(
        weights.len() == spec.num_params(),
        "{}: {} weights for a {spec} of {}",
        what(),
        weights.len(),
        spec.num_params()
    );
    let lineage: Option<Lineage> = match meta.get("lineage") {
        Some(j) => Some(
            serde_json::from_str(j)
                .with_context(|| format!("{}: its lineage does not parse", what()))?,
        ),
        None => None,
    };
    let version = lineage.as_ref().map_or(0, |l| l.version);
    ensure!(
        w.version == 0 || w.version == version,
        "{}: the file holds version {version}, not {}",
        what(),
        w.version
    );
    // An averaged export says so: `averaged_versions = "A..=V"`.
    let average = meta
        .get("averaged_versions")
        .and_then(|r| r.split_once("..="))
        .and_then(|(a, b)| {
            let (a, b) = (a.parse::<u64>().ok()?, b.parse::<u64>().ok()?);
            b.checked_add(1)?.checked_sub(a)
        })
        .unwrap_or(1);
    Ok(WarmActor {
        spec,
        weights,
        from: WarmSource {
            source: w.source.clone(),
            version,
            average,
        },
    })
}

/// The learner's reader of warm-start sources (`concerto_server::ReadWarm`): one of its own
/// experiments' stores, or a path on its machine.
pub fn reader() -> concerto_server::ReadWarm {
    std::sync::Arc::new(|w, store| {
        match store {
            Some(s) => read_store(s, &w.source, w),
            None => read(w),
        }
        .map_err(|e| format!("{e:#}"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_version_follows_the_last_at_sign() {
        let w = parse_source("runs/sim@12", 3).unwrap();
        assert_eq!(
            (w.source.as_str(), w.version, w.average),
            ("runs/sim", 12, 3)
        );
        let w = parse_source("runs/sim", 1).unwrap();
        assert_eq!((w.source.as_str(), w.version), ("runs/sim", 0));
        // Not a number after the `@`: part of the name.
        let w = parse_source("runs/a@b", 1).unwrap();
        assert_eq!((w.source.as_str(), w.version), ("runs/a@b", 0));
    }
}
