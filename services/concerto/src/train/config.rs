//! Resolving a training run's configuration: preset → `--config FILE.toml` tables → CLI flags.

use std::path::Path;

use anyhow::{Context, Result, bail};
use concerto_learner::LearnerConfig;
use concerto_rollout::RolloutConfig;
use concerto_sac::SacConfig;
use serde::{Deserialize, Serialize};

/// The resolved configuration of a run (written to DIR/config.json).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunConfig {
    pub preset: String,
    pub sac: SacConfig,
    pub rollout: RolloutConfig,
    pub learner: LearnerConfig,
}

/// Overlay the keys of `patch` on `base` (tables merge recursively, other values replace).
fn overlay(base: &mut toml::Value, patch: &toml::Value) {
    match (base, patch) {
        (toml::Value::Table(b), toml::Value::Table(p)) => {
            for (k, v) in p {
                match b.get_mut(k) {
                    Some(slot) => overlay(slot, v),
                    None => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, p) => *b = p.clone(),
    }
}

fn merged<T: Serialize + for<'de> Deserialize<'de>>(
    base: &T,
    patch: Option<&toml::Value>,
    table: &str,
    file: &Path,
) -> Result<T> {
    let Some(patch) = patch else {
        return Ok(serde_json::from_value(serde_json::to_value(base)?)?);
    };
    let mut v = toml::Value::try_from(base).context("encoding defaults")?;
    overlay(&mut v, patch);
    v.try_into().map_err(|e: toml::de::Error| {
        anyhow::anyhow!("{}: [{table}]: {}", file.display(), e.message())
    })
}

/// Build the run configuration from a preset and an optional TOML file with `[sac]`, `[rollout]`
/// and `[learner]` tables (unknown tables are an error).
pub fn resolve(preset: &str, file: Option<&Path>) -> Result<RunConfig> {
    let sac = concerto_sac::preset(preset)?;
    let rollout = RolloutConfig::default();
    let learner = LearnerConfig::default();
    let Some(path) = file else {
        return Ok(RunConfig {
            preset: preset.into(),
            sac,
            rollout,
            learner,
        });
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let doc: toml::Table = text
        .parse()
        .map_err(|e: toml::de::Error| anyhow::anyhow!("{}: {}", path.display(), e.message()))?;
    for k in doc.keys() {
        if !["sac", "rollout", "learner"].contains(&k.as_str()) {
            bail!(
                "{}: unknown table [{k}] (expected [sac], [rollout], [learner])",
                path.display()
            );
        }
    }
    Ok(RunConfig {
        preset: preset.into(),
        sac: merged(&sac, doc.get("sac"), "sac", path)?,
        rollout: merged(&rollout, doc.get("rollout"), "rollout", path)?,
        learner: merged(&learner, doc.get("learner"), "learner", path)?,
    })
}
