//! A farm file: the experiments a farm runs, as explicit entries and matrices of conditions ×
//! seeds × presets × controllers. `concerto experiment apply FARM.toml` creates each one on a
//! learner (the same file again is a no-op; a changed entry is refused by the learner).
//!
//! ```toml
//! [[matrix]]                       # Table 3: 4 conditions x 3 seeds
//! prefix = "table3"
//! conditions = ["20hz-standard", "40hz-standard", "40hz-maneuvering", "60hz-standard"]
//! seeds = [0, 1, 2]
//! presets = ["default"]            # optional, default ["default"]
//! controllers = ["pid"]            # optional, default ["pid"]
//! max_env_steps = 450000           # any other RunSpec field applies to every cell
//! worker_share = 1
//!
//! [[experiment]]                   # one experiment: `id` and RunSpec fields
//! id = "custom-30hz"
//! condition = "custom"
//! frequency_hz = 30.0
//! amplitudes_deg = [50.0, 50.0, 50.0, 50.0]
//! ```
//!
//! A matrix cell's id is `{prefix}-{condition}-s{seed}`, then `-{preset}` unless it is `default`
//! and `-{controller}` unless it is `pid`, so adding a cell never renames the others. Pure: the
//! caller reads the file.

use std::collections::BTreeSet;

use crate::RunSpec;

/// One experiment of a farm.
#[derive(Debug, Clone, PartialEq)]
pub struct FarmEntry {
    pub id: String,
    pub spec: RunSpec,
}

#[derive(Debug, thiserror::Error, PartialEq)]
#[error("{place}: {reason}")]
pub struct FarmError {
    /// `line N`, `experiment K`, `matrix K` or an experiment id.
    pub place: String,
    pub reason: String,
}

fn err(place: impl Into<String>, reason: impl std::fmt::Display) -> FarmError {
    FarmError {
        place: place.into(),
        reason: reason.to_string(),
    }
}

/// The string list `key` of `t` (removed from it), or `default`.
fn strings(
    t: &mut toml::Table,
    key: &str,
    default: &[&str],
    place: &str,
) -> Result<Vec<String>, FarmError> {
    match t.remove(key) {
        None => Ok(default.iter().map(|s| s.to_string()).collect()),
        Some(toml::Value::Array(a)) if !a.is_empty() => a
            .into_iter()
            .map(|v| match v {
                toml::Value::String(s) => Ok(s),
                other => Err(err(place, format!("{key}: `{other}` is not a string"))),
            })
            .collect(),
        Some(_) => Err(err(place, format!("{key} must be a non-empty list"))),
    }
}

fn spec_of(t: toml::Table, place: &str) -> Result<RunSpec, FarmError> {
    toml::Value::Table(t)
        .try_into()
        .map_err(|e: toml::de::Error| err(place, e.message()))
}

/// Every experiment of the farm file `text`, in file order (explicit entries, then each matrix
/// row by row: conditions, then seeds, presets, controllers).
pub fn parse_farm(text: &str) -> Result<Vec<FarmEntry>, FarmError> {
    let mut doc: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        let place = e
            .span()
            .map(|s| format!("line {}", text[..s.start].lines().count().max(1)))
            .unwrap_or_else(|| "farm file".into());
        err(place, e.message())
    })?;
    let mut out = Vec::new();
    let tables = |doc: &mut toml::Table, key: &str| -> Result<Vec<toml::Table>, FarmError> {
        match doc.remove(key) {
            None => Ok(Vec::new()),
            Some(toml::Value::Array(a)) => a
                .into_iter()
                .map(|v| match v {
                    toml::Value::Table(t) => Ok(t),
                    _ => Err(err(key, "must be [[tables]]")),
                })
                .collect(),
            Some(_) => Err(err(key, format!("must be [[{key}]] tables"))),
        }
    };
    for (k, mut t) in tables(&mut doc, "experiment")?.into_iter().enumerate() {
        let place = format!("experiment {}", k + 1);
        let id = match t.remove("id") {
            Some(toml::Value::String(s)) => s,
            _ => return Err(err(place, "needs an `id` string")),
        };
        out.push(FarmEntry {
            spec: spec_of(t, &format!("experiment `{id}`"))?,
            id,
        });
    }
    for (k, mut t) in tables(&mut doc, "matrix")?.into_iter().enumerate() {
        let place = format!("matrix {}", k + 1);
        let prefix = match t.remove("prefix") {
            Some(toml::Value::String(s)) if !s.is_empty() => s,
            _ => return Err(err(place, "needs a `prefix` string")),
        };
        let conditions = strings(&mut t, "conditions", &[], &place)?;
        if conditions.is_empty() {
            return Err(err(place, "needs `conditions`"));
        }
        let presets = strings(&mut t, "presets", &["default"], &place)?;
        let controllers = strings(&mut t, "controllers", &["pid"], &place)?;
        let seeds: Vec<u64> = match t.remove("seeds") {
            None => vec![0],
            Some(v) => v
                .try_into()
                .map_err(|_| err(&place, "seeds must be a list of non-negative integers"))?,
        };
        for key in ["condition", "seed", "preset", "controller"] {
            if t.contains_key(key) {
                return Err(err(
                    &place,
                    format!("`{key}` is a matrix axis: write `{key}s = [...]`"),
                ));
            }
        }
        for c in &conditions {
            for &seed in &seeds {
                for p in &presets {
                    for ctl in &controllers {
                        let mut id = format!("{prefix}-{c}-s{seed}");
                        if p != "default" {
                            id.push_str(&format!("-{p}"));
                        }
                        if ctl != "pid" {
                            id.push_str(&format!("-{ctl}"));
                        }
                        let mut cell = t.clone();
                        cell.insert("condition".into(), toml::Value::String(c.clone()));
                        cell.insert("preset".into(), toml::Value::String(p.clone()));
                        cell.insert("controller".into(), toml::Value::String(ctl.clone()));
                        let seed_value = i64::try_from(seed)
                            .map_err(|_| err(&place, format!("seed {seed} is too large")))?;
                        cell.insert("seed".into(), toml::Value::Integer(seed_value));
                        out.push(FarmEntry {
                            spec: spec_of(cell, &format!("{place} cell `{id}`"))?,
                            id,
                        });
                    }
                }
            }
        }
    }
    if let Some(k) = doc.keys().next() {
        return Err(err(
            "farm file",
            format!("unknown top-level key `{k}` (only [[experiment]] and [[matrix]])"),
        ));
    }
    let mut seen = BTreeSet::new();
    for e in &out {
        if !seen.insert(e.id.as_str()) {
            return Err(err(&e.id, "this id is listed twice"));
        }
    }
    if out.is_empty() {
        return Err(err("farm file", "lists no experiment"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use concerto_plant::NamedCondition;

    use super::*;

    #[test]
    fn a_matrix_expands_to_stable_ids_with_the_shared_fields() {
        let f = parse_farm(
            r#"
[[matrix]]
prefix = "t3"
conditions = ["20hz-standard", "60hz-standard"]
seeds = [0, 2]
controllers = ["pid", "pd"]
max_env_steps = 450000
worker_share = 2

[[experiment]]
id = "one"
condition = "custom"
frequency_hz = 30.0
amplitudes_deg = [50.0, 50.0, 50.0, 50.0]
"#,
        )
        .unwrap();
        let ids: Vec<&str> = f.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(
            ids,
            [
                "one",
                "t3-20hz-standard-s0",
                "t3-20hz-standard-s0-pd",
                "t3-20hz-standard-s2",
                "t3-20hz-standard-s2-pd",
                "t3-60hz-standard-s0",
                "t3-60hz-standard-s0-pd",
                "t3-60hz-standard-s2",
                "t3-60hz-standard-s2-pd",
            ]
        );
        let cell = &f[3].spec;
        assert_eq!(cell.condition, NamedCondition::Hz20Standard);
        assert_eq!((cell.seed, cell.max_env_steps), (2, Some(450_000)));
        assert_eq!(cell.worker_share, Some(2));
        assert_eq!(f[0].spec.frequency_hz, Some(30.0));
        assert_eq!(f[0].spec.max_env_steps, None);
    }

    #[test]
    fn an_experiment_says_where_it_starts_from() {
        let f = parse_farm(
            "[[experiment]]\nid = \"bench-a\"\ncondition = \"40hz-standard\"\n\
             [experiment.warm_start]\nsource = \"/data/robust\"\naverage = 50\n",
        )
        .unwrap();
        assert_eq!(
            f[0].spec.warm_start,
            Some(crate::WarmStart {
                source: "/data/robust".into(),
                version: 0,
                average: 50,
            })
        );
    }

    #[test]
    fn mistakes_are_named() {
        let e = |t: &str| parse_farm(t).unwrap_err().to_string();
        assert!(e("[[matrix]]\nprefix = \"x\"\n").contains("matrix 1: needs `conditions`"));
        assert!(
            e("[[matrix]]\nprefix = \"x\"\nconditions = [\"20hz-standard\"]\nseed = 1\n")
                .contains("`seed` is a matrix axis")
        );
        assert!(e("[[experiment]]\ncondition = \"20hz-standard\"\n").contains("needs an `id`"));
        assert!(
            e("[[experiment]]\nid = \"a\"\ncondition = \"20hz-standard\"\ngama = 1\n")
                .contains("experiment `a`")
        );
        assert!(
            e("[[experiment]]\nid = \"a\"\ncondition = \"20hz-standard\"\n[[experiment]]\nid = \"a\"\ncondition = \"20hz-standard\"\n")
                .contains("listed twice")
        );
        assert!(e("x = 1\n").contains("unknown top-level key `x`"));
        assert!(e("[[experiment\n").starts_with("line 1"));
        assert!(e("").contains("lists no experiment"));
    }
}
