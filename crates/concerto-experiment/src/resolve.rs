//! [`RunSpec::resolve`]: preset → TOML overrides → the spec's own fields, then every `validate()`
//! of the core and the size bounds of [`Limits`]. Pure: reads no file, writes nothing, so a learner
//! can refuse a spec before anything of it exists on disk.

use concerto_learner::LearnerConfig;
use concerto_plant::{
    BenchDistribution, BenchPlan, BenchRealism, Condition, PlantFile, PlantParams,
};
use concerto_rollout::RolloutConfig;
use concerto_sac::SacConfig;
use serde::{Deserialize, Serialize};

use crate::{RunSpec, SpecError};

/// The resolved hyper-parameters of a run (written to DIR/config.json, sent to workers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    pub preset: String,
    pub sac: SacConfig,
    pub rollout: RolloutConfig,
    pub learner: LearnerConfig,
}

/// A spec with everything it implies, checked.
#[derive(Debug, Clone, PartialEq)]
pub struct ResolvedRun {
    pub spec: RunSpec,
    pub config: RunConfig,
    pub condition: Condition,
    pub params: PlantParams,
    pub realism: BenchRealism,
    /// The distribution each worker draws its bench from (`realism_toml`), if any.
    pub benches: Option<BenchDistribution>,
}

/// Bounds on what one spec may ask of the machine. A learner serves many clients: a spec must not
/// be able to allocate the host away, or tie its experiment thread up for hours per batch.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Bytes of the replay ring: capacity × (2 · obs_dim + act_dim + 2) × 4.
    pub max_replay_bytes: u64,
    /// Length of `config_toml` and of `plant_toml`, bytes.
    pub max_toml_bytes: usize,
    /// n and m of eq (95).
    pub max_history: usize,
    /// Width of any hidden layer, and number of hidden layers of a network.
    pub max_width: usize,
    pub max_layers: usize,
    pub max_batch_size: usize,
    /// Gradient updates owed per transition.
    pub max_updates_per_transition: f64,
    /// Reward samples of the composer's window and period.
    pub max_composer_window: usize,
    /// Whole 0.5 ms steps of simulated actuation delay.
    pub max_delay_steps: u32,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_replay_bytes: 2 << 30,
            max_toml_bytes: 64 << 10,
            max_history: 64,
            max_width: 4096,
            max_layers: 8,
            max_batch_size: 1 << 16,
            max_updates_per_transition: 64.0,
            max_composer_window: 1_000_000,
            max_delay_steps: 1000,
        }
    }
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

/// `base` with the keys of `patch` laid over it, read back as `T` (unknown keys are refused).
fn merged<T: Serialize + for<'de> Deserialize<'de>>(
    base: &T,
    patch: Option<&toml::Value>,
    field: &str,
) -> Result<T, SpecError> {
    let mut v = toml::Value::try_from(base).map_err(|e| SpecError::new(field, e))?;
    if let Some(p) = patch {
        overlay(&mut v, p);
    }
    v.try_into()
        .map_err(|e: toml::de::Error| SpecError::new(field, e.message()))
}

/// Parse a TOML document of at most `max` bytes whose top-level keys are all in `tables`.
fn parse_tables(
    text: &str,
    field: &str,
    tables: &[&str],
    max: usize,
) -> Result<toml::Table, SpecError> {
    if text.len() > max {
        return Err(SpecError::new(
            field,
            format!("is {} bytes; at most {max} are accepted", text.len()),
        ));
    }
    let doc: toml::Table = text.parse().map_err(|e: toml::de::Error| {
        // The message only: toml's Display quotes the offending line, which may be huge.
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        match line {
            Some(l) => SpecError::new(field, format!("line {l}: {}", e.message())),
            None => SpecError::new(field, e.message()),
        }
    })?;
    if let Some(k) = doc.keys().find(|k| !tables.contains(&k.as_str())) {
        let expected: Vec<String> = tables.iter().map(|t| format!("[{t}]")).collect();
        return Err(SpecError::new(
            field,
            format!(
                "unknown table [{}] (expected {})",
                truncate(k, 64),
                expected.join(", ")
            ),
        ));
    }
    Ok(doc)
}

/// At most `n` characters of `s` (names from a peer are quoted, never echoed whole).
pub fn truncate(s: &str, n: usize) -> String {
    match s.char_indices().nth(n) {
        Some((i, _)) => format!("{}…", &s[..i]),
        None => s.to_string(),
    }
}

fn check(ok: bool, field: &str, reason: impl std::fmt::Display) -> Result<(), SpecError> {
    if ok {
        Ok(())
    } else {
        Err(SpecError::new(field, reason))
    }
}

impl RunSpec {
    /// Everything the spec implies, checked against the core's `validate()`s and `limits`.
    pub fn resolve(&self, limits: &Limits) -> Result<ResolvedRun, SpecError> {
        if self.max_env_steps == Some(0) {
            return Err(SpecError::new(
                "max_env_steps",
                "must be at least 1 (leave it unset for an experiment without an end)",
            ));
        }
        if let Some(w) = &self.warm_start {
            if w.source.is_empty() || w.source.len() > 4096 {
                return Err(SpecError::new(
                    "warm_start.source",
                    "must name a run directory, an experiment directory, a safetensors file or experiment:ID (1 to 4096 bytes)",
                ));
            }
            if w.average == 0 || (w.version != 0 && w.average > w.version) {
                return Err(SpecError::new(
                    "warm_start.average",
                    format!(
                        "must be 1 to the version taken ({}), got {}",
                        w.version, w.average
                    ),
                ));
            }
        }
        if matches!(self.worker_share, Some(0) | Some(1025..)) {
            return Err(SpecError::new(
                "worker_share",
                "must be 1 to 1024 (leave it unset for 1)",
            ));
        }
        let condition = self.condition()?;
        let sac = concerto_sac::preset(&self.preset).map_err(|_| {
            SpecError::new(
                "preset",
                format!(
                    "must be default or paper, got `{}`",
                    truncate(&self.preset, 64)
                ),
            )
        })?;
        let doc = parse_tables(
            &self.config_toml,
            "config_toml",
            &["sac", "rollout", "learner"],
            limits.max_toml_bytes,
        )?;
        let mut config = RunConfig {
            preset: self.preset.clone(),
            sac: merged(&sac, doc.get("sac"), "config_toml [sac]")?,
            rollout: merged(
                &RolloutConfig::default(),
                doc.get("rollout"),
                "config_toml [rollout]",
            )?,
            learner: merged(
                &LearnerConfig::default(),
                doc.get("learner"),
                "config_toml [learner]",
            )?,
        };
        config.sac.seed = self.seed;
        config.rollout.controller = self.controller;
        if let Some(actor) = self.actor {
            config.sac.actor = actor;
        }
        match (self.composer, config.learner.composer.as_mut()) {
            (crate::ComposerChoice::None, _) => config.learner.composer = None,
            (c, Some(composer)) => {
                if let Some(m) = c.mode() {
                    composer.mode = m;
                }
            }
            (c, None) if c.mode().is_some() => {
                return Err(SpecError::new(
                    "composer",
                    format!(
                        "`{}` needs the composer, which config_toml [learner] turned off",
                        c.as_str()
                    ),
                ));
            }
            (_, None) => {}
        }
        let plant = parse_tables(
            &self.plant_toml,
            "plant_toml",
            &["plant", "realism"],
            limits.max_toml_bytes,
        )?;
        let file = PlantFile {
            plant: merged(
                &PlantParams::default(),
                plant.get("plant"),
                "plant_toml [plant]",
            )?,
            realism: merged(
                &BenchRealism::default(),
                plant.get("realism"),
                "plant_toml [realism]",
            )?,
        };
        file.plant
            .validate()
            .map_err(|e| SpecError::new("plant_toml [plant]", e))?;
        file.realism
            .check_perturbation_range(&file.plant)
            .map_err(|e| SpecError::new("plant_toml [realism]", e))?;
        check(
            file.realism.actuation_delay_steps <= limits.max_delay_steps,
            "plant_toml [realism]",
            format!(
                "actuation_delay_steps must be <= {}",
                limits.max_delay_steps
            ),
        )?;
        let benches = self.benches(&file, limits)?;
        check_config(&config, limits)?;
        Ok(ResolvedRun {
            spec: self.clone(),
            config,
            condition,
            params: file.plant,
            realism: file.realism,
            benches,
        })
    }

    /// `realism_toml` parsed and checked: bounded like the other TOML texts, its delay within
    /// `limits`, every perturbed name a plant parameter, and not beside a `plant_toml` [realism]
    /// (one bench for all, or a distribution: not both).
    fn benches(
        &self,
        file: &PlantFile,
        limits: &Limits,
    ) -> Result<Option<BenchDistribution>, SpecError> {
        if self.realism_toml.trim().is_empty() {
            return Ok(None);
        }
        check(
            self.realism_toml.len() <= limits.max_toml_bytes,
            "realism_toml",
            format!(
                "{} bytes, more than {}",
                self.realism_toml.len(),
                limits.max_toml_bytes
            ),
        )?;
        check(
            file.realism.is_ideal(),
            "realism_toml",
            "give the bench's imperfections either as plant_toml [realism] (one bench for every worker) or as realism_toml (a distribution), not both",
        )?;
        let d = parse_benches(&self.realism_toml)?;
        check(
            d.actuation_delay_steps
                .is_none_or(|[_, hi]| hi <= limits.max_delay_steps),
            "realism_toml",
            format!(
                "actuation_delay_steps must be <= {}",
                limits.max_delay_steps
            ),
        )?;
        // Every draw has the same σs; the check covers every factor any worker can draw.
        d.draw(self.seed, 0)
            .check_perturbation_range(&file.plant)
            .map_err(|e| SpecError::new("realism_toml", e))?;
        Ok(Some(d))
    }

    /// The condition: a Table 1 name alone, or `custom` with frequency and amplitudes.
    pub fn condition(&self) -> Result<Condition, SpecError> {
        match self.condition.condition() {
            Some(c) => {
                if self.frequency_hz.is_some()
                    || self.amplitudes_deg.is_some()
                    || self.phases_rad.is_some()
                {
                    return Err(SpecError::new(
                        "condition",
                        format!(
                            "frequency/amplitudes/phases apply to `custom` only (got `{}`)",
                            self.condition
                        ),
                    ));
                }
                Ok(c)
            }
            None => {
                let f = self.frequency_hz.ok_or_else(|| {
                    SpecError::new("frequency_hz", "a custom condition needs a frequency")
                })?;
                let a = self.amplitudes_deg.ok_or_else(|| {
                    SpecError::new("amplitudes_deg", "a custom condition needs four amplitudes")
                })?;
                Condition::custom(f, a, self.phases_rad).map_err(|e| SpecError::new("condition", e))
            }
        }
    }
}

/// The core's own checks, then the size bounds (checked arithmetic: a bound is never computed
/// with an overflow).
fn check_config(c: &RunConfig, l: &Limits) -> Result<(), SpecError> {
    let sac = "config_toml [sac]";
    c.sac.validate().map_err(|e| SpecError::new(sac, e))?;
    if let Some(comp) = &c.learner.composer {
        comp.validate()
            .map_err(|e| SpecError::new("config_toml [learner.composer]", e))?;
        check(
            comp.window <= l.max_composer_window && comp.period <= l.max_composer_window,
            "config_toml [learner.composer]",
            format!("window and period must be <= {}", l.max_composer_window),
        )?;
    }
    check(
        c.learner.publish_every_updates >= 1,
        "config_toml [learner]",
        "publish_every_updates must be >= 1",
    )?;
    check(
        (1..=1 << 24).contains(&c.learner.max_lag_transitions),
        "config_toml [learner]",
        "max_lag_transitions must be between 1 and 16777216",
    )?;
    check(
        (1..=64).contains(&c.learner.threads),
        "config_toml [learner]",
        "threads must be between 1 and 64",
    )?;
    let r = &c.rollout;
    let ro = "config_toml [rollout]";
    check(
        r.n_ref <= l.max_history && r.m_hist <= l.max_history,
        ro,
        format!("n_ref and m_hist must be <= {}", l.max_history),
    )?;
    c.rollout
        .layout()
        .validate()
        .map_err(|e| SpecError::new(ro, e))?;
    check(
        r.torque_scale.is_finite() && r.torque_scale > 0.0,
        ro,
        "torque_scale must be a positive number of N·m",
    )?;
    check(
        r.supervisor_deg
            .is_none_or(|d| d.is_finite() && d > 0.0 && d < 90.0),
        ro,
        "supervisor_deg must be in (0, 90)",
    )?;
    check(
        r.supervisor_horizon_ms.is_finite() && r.supervisor_horizon_ms >= 0.0,
        ro,
        "supervisor_horizon_ms must be >= 0",
    )?;
    check(
        r.classical_clamp.is_none_or(|t| t.is_finite() && t > 0.0),
        ro,
        "classical_clamp must be positive",
    )?;
    check(
        r.classical_derivative_filter
            .is_none_or(|n| (1..=l.max_history as u32).contains(&n)),
        ro,
        format!(
            "classical_derivative_filter must be 1..={} controller updates",
            l.max_history
        ),
    )?;
    let s = &c.sac;
    for (name, widths) in [
        ("actor_hidden", &s.actor_hidden),
        ("critic_hidden", &s.critic_hidden),
    ] {
        check(
            widths.len() <= l.max_layers && widths.iter().all(|&w| w <= l.max_width),
            sac,
            format!(
                "{name} must have at most {} layers of at most {} units",
                l.max_layers, l.max_width
            ),
        )?;
    }
    check(
        s.concerto_hidden <= l.max_width,
        sac,
        format!("concerto_hidden must be <= {}", l.max_width),
    )?;
    check(
        s.batch_size <= l.max_batch_size,
        sac,
        format!("batch_size must be <= {}", l.max_batch_size),
    )?;
    check(
        s.updates_per_transition <= l.max_updates_per_transition,
        sac,
        format!(
            "updates_per_transition must be <= {}",
            l.max_updates_per_transition
        ),
    )?;
    let bytes = replay_bytes(s.replay_capacity, r.layout().obs_dim());
    check(
        bytes.is_some_and(|b| b <= l.max_replay_bytes),
        sac,
        format!(
            "replay_capacity {} needs {} of memory; at most {} MiB are allowed",
            s.replay_capacity,
            bytes.map_or("more than 2^64 bytes".into(), |b| format!(
                "{} MiB",
                b >> 20
            )),
            l.max_replay_bytes >> 20
        ),
    )?;
    Ok(())
}

/// A bench distribution's TOML text (docs/robustness.md), parsed and validated.
pub fn parse_benches(text: &str) -> Result<BenchDistribution, SpecError> {
    let d: BenchDistribution = toml::from_str(text)
        .map_err(|e| SpecError::new("realism_toml", truncate(&e.to_string(), 256)))?;
    d.validate()
        .map_err(|e| SpecError::new("realism_toml", e))?;
    Ok(d)
}

/// Bytes of a replay ring of `capacity` transitions: obs, next_obs, 4 actions, reward, done as f32.
pub fn replay_bytes(capacity: usize, obs_dim: usize) -> Option<u64> {
    let per = obs_dim.checked_mul(2)?.checked_add(4 + 2)?.checked_mul(4)?;
    u64::try_from(capacity).ok()?.checked_mul(per as u64)
}

impl ResolvedRun {
    /// The actor this run's learner builds (4 actions: one torque per wing), what a warm
    /// start's source must be.
    pub fn actor_spec(&self) -> concerto_sac::ActorSpec {
        self.config.sac.actor_spec(self.config.rollout.layout(), 4)
    }

    /// The bench worker `identity` flies: its draw from the experiment's distribution under the
    /// experiment's seed, or the one bench of `plant_toml`.
    pub fn bench_for(&self, identity: u64) -> BenchRealism {
        match &self.benches {
            Some(d) => d.draw(self.spec.seed, identity),
            None => self.realism.clone(),
        }
    }

    /// Every bench worker `identity` flies: [`ResolvedRun::bench_for`] first, then the
    /// distribution's redraws (`redraw_every_steps`) if it has them.
    pub fn bench_plan(&self, identity: u64) -> BenchPlan {
        match &self.benches {
            Some(d) => BenchPlan::drawn(d, self.spec.seed, identity),
            None => BenchPlan::fixed(self.realism.clone()),
        }
    }

    /// Replay memory this run will hold when its ring is full.
    pub fn replay_bytes(&self) -> u64 {
        replay_bytes(
            self.config.sac.replay_capacity,
            self.config.rollout.layout().obs_dim(),
        )
        .unwrap_or(u64::MAX)
    }
}

#[cfg(test)]
mod tests {
    use concerto_plant::NamedCondition;

    use super::*;

    const MIX: &str = "angle_noise_deg = [0.0, 0.25]\nactuation_delay_steps = [0, 1]\ntorque_limit = 0.5\n[perturb]\nj_motor = 0.1\n";

    fn spec(realism_toml: &str, plant_toml: &str) -> RunSpec {
        RunSpec {
            realism_toml: realism_toml.into(),
            plant_toml: plant_toml.into(),
            ..RunSpec::new(NamedCondition::Hz40Standard)
        }
    }

    #[test]
    fn each_worker_draws_its_own_bench_from_the_seed() {
        let r = spec(MIX, "").resolve(&Limits::default()).unwrap();
        assert_eq!(
            r.bench_for(3),
            r.bench_for(3),
            "a restarted worker flies the same bench"
        );
        assert_ne!(r.bench_for(3), r.bench_for(4));
        assert_eq!(r.bench_for(3).torque_limit, Some(0.5));
        let nominal = spec("", "").resolve(&Limits::default()).unwrap();
        assert!(nominal.benches.is_none());
        assert!(nominal.bench_for(3).is_ideal());
    }

    #[test]
    fn a_bad_distribution_is_refused_naming_realism_toml() {
        for (realism, plant, needle) in [
            (MIX, "[realism]\nangle_noise_deg = 0.1\n", "not both"),
            ("angle_noise = 1", "", "unknown field"),
            (
                "[perturb]\nno_such_parameter = 0.1",
                "",
                "no_such_parameter",
            ),
            (
                "actuation_delay_steps = [0, 100000]",
                "",
                "actuation_delay_steps must be",
            ),
            ("torque_limit = [0.6, 0.4]", "", "low end"),
        ] {
            let e = spec(realism, plant)
                .resolve(&Limits::default())
                .unwrap_err();
            assert_eq!(e.field, "realism_toml", "{realism}: {e}");
            assert!(e.to_string().contains(needle), "{realism}: {e}");
        }
    }

    /// Every float that reaches the plant or the optimiser is bounded at creation, and a
    /// distribution's whole range is checked, not one draw: the values a hostile client sent
    /// (each accepted before, then failing every worker or the restore) are refused naming
    /// their field.
    #[test]
    fn values_no_plant_or_optimiser_survives_are_refused_at_creation() {
        let custom = |f: f64| RunSpec {
            condition: NamedCondition::Custom,
            frequency_hz: Some(f),
            amplitudes_deg: Some([60.0; 4]),
            ..RunSpec::new(NamedCondition::Hz40Standard)
        };
        let config = |toml: &str| RunSpec {
            config_toml: toml.into(),
            ..RunSpec::new(NamedCondition::Hz40Standard)
        };
        let cases: Vec<(RunSpec, &str, &str)> = vec![
            (
                spec("angle_noise_deg = 1e300", ""),
                "realism_toml",
                "angle_noise_deg",
            ),
            (
                spec("", "[realism]\nangle_noise_deg = 1e300\n"),
                "plant_toml [realism]",
                "angle_noise_deg",
            ),
            (
                spec("", "[plant]\nj_motor = 1e300\n"),
                "plant_toml [plant]",
                "j_motor",
            ),
            (
                spec("[perturb]\nj_motor = 2000\n", ""),
                "realism_toml",
                "j_motor",
            ),
            (
                spec("", "[realism]\n[realism.perturb]\nj_motor = 2000\n"),
                "plant_toml [realism]",
                "j_motor",
            ),
            (
                spec("torque_limit = [0.1, 1e300]", ""),
                "realism_toml",
                "torque_limit",
            ),
            (custom(1e9), "condition", "frequency"),
            (
                config("[sac]\nreward_scale = 1e300\n"),
                "config_toml [sac]",
                "reward_scale",
            ),
            (
                config("[sac]\nlr_actor = 1e300\nlr_critic = 1e300\n"),
                "config_toml [sac]",
                "lr_actor",
            ),
        ];
        for (s, field, needle) in cases {
            let e = s.resolve(&Limits::default()).unwrap_err();
            assert_eq!(e.field, field, "{needle}: {e}");
            assert!(e.to_string().contains(needle), "{needle}: {e}");
        }
        // The largest σ allowed: every corner of its range is a plant, so every worker's draw is.
        let ok = spec("[perturb]\nj_motor = 1.0\nc_t = 1.0\n", "");
        let r = ok.resolve(&Limits::default()).unwrap();
        for w in 0..64 {
            concerto_plant::BenchRealism::perturb_params(&r.bench_for(w), &r.params).unwrap();
        }
        custom(100.0).resolve(&Limits::default()).unwrap();
    }

    /// The angle filter is part of the observation: the learner's actor, the host contract and
    /// every worker read it from the one layout; a filter of 0 slots is refused naming its table.
    #[test]
    fn the_angle_filter_travels_in_the_layout() {
        let mut s = spec("", "");
        s.config_toml = "[rollout]\nangle_filter_slots = 4\n".into();
        let r = s.resolve(&Limits::default()).unwrap();
        assert_eq!(r.config.rollout.layout().angle_filter_slots, Some(4));
        assert_eq!(r.host_contract().layout, r.config.rollout.layout());
        assert_eq!(
            spec("", "")
                .resolve(&Limits::default())
                .unwrap()
                .host_contract()
                .layout
                .angle_filter_slots,
            None
        );
        s.config_toml = "[rollout]\nangle_filter_slots = 0\n".into();
        let e = s.resolve(&Limits::default()).unwrap_err();
        assert_eq!(e.field, "config_toml [rollout]", "{e}");
        assert!(e.to_string().contains("angle_filter_slots"), "{e}");
    }

    /// Every file the docs point `--config` or `--realism` at (`deploy/realism/`) resolves: a
    /// run config (tables `[rollout]`, `[sac]`, `[learner]`) as `config_toml`, any other file as a
    /// bench distribution. A shipped file that a key rename broke fails here, not in a user's run.
    #[test]
    fn every_shipped_realism_file_resolves() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/realism");
        let mut seen = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().and_then(|e| e.to_str()) != Some("toml") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let doc: toml::Table = toml::from_str(&text).unwrap();
            let is_config = ["rollout", "sac", "learner"]
                .iter()
                .any(|k| doc.contains_key(*k));
            let mut s = spec(if is_config { "" } else { text.as_str() }, "");
            if is_config {
                s.config_toml = text.clone();
            }
            let r = s.resolve(&Limits::default());
            assert!(r.is_ok(), "{}: {:?}", path.display(), r.err());
            seen += 1;
        }
        assert!(seen >= 10, "only {seen} files in {}", dir.display());
    }

    /// `[learner] threads` and the realtime backlog bound are refused outside their ranges, naming
    /// the table; in range they reach the learner's configuration.
    #[test]
    fn learner_threads_and_backlog_are_bounded() {
        for bad in ["threads = 0", "threads = 65", "max_lag_transitions = 0"] {
            let mut s = spec("", "");
            s.config_toml = format!("[learner]\n{bad}\n");
            let e = s.resolve(&Limits::default()).unwrap_err();
            assert_eq!(e.field, "config_toml [learner]", "{bad}: {e}");
        }
        let mut s = spec("", "");
        s.config_toml = "[learner]\npace = \"realtime\"\nthreads = 2\n".into();
        let r = s.resolve(&Limits::default()).unwrap();
        assert_eq!(r.config.learner.threads, 2);
        assert_eq!(r.config.learner.pace, concerto_learner::Pace::Realtime);
    }

    /// The partner's derivative filter reaches the host contract; 0 updates (or more than the
    /// history limit) is refused naming the setting.
    #[test]
    fn the_partner_derivative_filter_reaches_the_host() {
        let mut s = spec("", "");
        s.config_toml = "[rollout]\nclassical_derivative_filter = 3\n".into();
        let r = s.resolve(&Limits::default()).unwrap();
        assert_eq!(
            r.host_contract()
                .classical
                .and_then(|c| c.derivative_filter),
            Some(3)
        );
        for bad in [0, 65] {
            s.config_toml = format!("[rollout]\nclassical_derivative_filter = {bad}\n");
            let e = s.resolve(&Limits::default()).unwrap_err();
            assert_eq!(e.field, "config_toml [rollout]", "{e}");
            assert!(e.to_string().contains("classical_derivative_filter"), "{e}");
        }
    }
}
