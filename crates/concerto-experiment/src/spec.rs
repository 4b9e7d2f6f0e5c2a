//! `RunSpec`: the one description of an experiment. `concerto train`'s flags, the protocol's
//! `ExperimentSpec` and a learner's `experiment.json` all convert to and from it; nothing else
//! describes what to train.

use concerto_composer::ComposerMode;
use concerto_plant::NamedCondition;
use concerto_rollout::TrainController;
use concerto_sac::ActorKind;
use serde::{Deserialize, Serialize};

/// Which rule set publishes policies: the configuration's (`[learner.composer]`, faithful by
/// default), one named mode, or none (SAC's actor as is, the §4.4 ablation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ComposerChoice {
    #[default]
    Config,
    Faithful,
    Guarded,
    None,
}

impl ComposerChoice {
    pub fn as_str(self) -> &'static str {
        match self {
            ComposerChoice::Config => "config",
            ComposerChoice::Faithful => "faithful",
            ComposerChoice::Guarded => "guarded",
            ComposerChoice::None => "none",
        }
    }

    /// The mode it forces on the composer, if any.
    pub fn mode(self) -> Option<ComposerMode> {
        match self {
            ComposerChoice::Faithful => Some(ComposerMode::Faithful),
            ComposerChoice::Guarded => Some(ComposerMode::Guarded),
            ComposerChoice::Config | ComposerChoice::None => None,
        }
    }
}

impl std::str::FromStr for ComposerChoice {
    type Err = String;

    /// `config` (or empty), `faithful`, `guarded` or `none`.
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "" | "config" => Ok(Self::Config),
            "faithful" => Ok(Self::Faithful),
            "guarded" => Ok(Self::Guarded),
            "none" => Ok(Self::None),
            other => Err(format!(
                "must be config, faithful, guarded or none, got `{other}`"
            )),
        }
    }
}

fn default_preset() -> String {
    "default".into()
}

fn default_controller() -> TrainController {
    TrainController::Pid
}

/// What to train. Every field but `condition` has a default, so `{"condition": "40hz-standard"}`
/// is a whole spec. Plain data: [`RunSpec::resolve`](crate::RunSpec::resolve) checks it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    /// One of Table 1's conditions, or `custom` with the three fields below.
    pub condition: NamedCondition,
    /// Flapping frequency, Hz (custom only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frequency_hz: Option<f64>,
    /// A1..A4, degrees (custom only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub amplitudes_deg: Option<[f64; 4]>,
    /// ϕ1..ϕ4, radians (custom only; default 0, 0, π, π).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phases_rad: Option<[f64; 4]>,
    /// Classical partner of the policy; `none` = pure SAC on every slot (§4.2).
    #[serde(default = "default_controller")]
    pub controller: TrainController,
    /// Hyper-parameter preset: `default` (what works here) or `paper` (§4.1 exactly).
    #[serde(default = "default_preset")]
    pub preset: String,
    /// Actor network; `None` = the preset's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor: Option<ActorKind>,
    #[serde(default)]
    pub composer: ComposerChoice,
    /// Seed of every random stream of the run.
    #[serde(default)]
    pub seed: u64,
    /// TOML text with `[sac]`, `[rollout]` and `[learner]` tables overriding the preset.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub config_toml: String,
    /// TOML text with a `[plant]` table of parameters and a `[realism]` table.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub plant_toml: String,
    /// Env steps (summed over the workers' reports) after which the experiment is finished: its
    /// final summary is written and no more batches are taken (§4.1 trains 450,000). `None`: it
    /// runs until stopped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_env_steps: Option<u64>,
    /// Workers a farm gives this experiment before it gives any a second share (`worker
    /// --farm`; default 1). Training does not depend on it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worker_share: Option<u32>,
    /// TOML text of a distribution of benches (`concerto_plant::BenchDistribution`,
    /// docs/robustness.md): every worker flies its own draw, chosen by the experiment's seed and
    /// the worker's id (domain randomisation). Empty: every worker flies `plant_toml`'s bench.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub realism_toml: String,
    /// Start from a stored policy's actor instead of random weights (docs/sim-to-bench.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start: Option<WarmStart>,
}

/// Where a warm-started experiment's first actor comes from. **What is carried: the actor
/// only.** The critics, α, the optimiser's moments and the replay start fresh: the source's
/// critics value the source's benches, and a bench's own transitions are what the new experiment
/// is for. The actor is version 1 (branch `warm_start`), bit for bit, before any update.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WarmStart {
    /// A run directory, a learner's experiment directory, a `policy export` safetensors file, or
    /// (on a learner) `experiment:ID`, one of its experiments.
    pub source: String,
    /// The version taken; 0 = the source's latest (recorded resolved once the source is read).
    #[serde(default)]
    pub version: u64,
    /// The mean of this many versions ending at `version` (1 = that version alone).
    #[serde(default = "one")]
    pub average: u64,
}

fn one() -> u64 {
    1
}

impl RunSpec {
    /// A spec of a Table 1 condition with every other field at its default.
    pub fn new(condition: NamedCondition) -> Self {
        RunSpec {
            condition,
            frequency_hz: None,
            amplitudes_deg: None,
            phases_rad: None,
            controller: default_controller(),
            preset: default_preset(),
            actor: None,
            composer: ComposerChoice::Config,
            seed: 0,
            config_toml: String::new(),
            plant_toml: String::new(),
            max_env_steps: None,
            worker_share: None,
            realism_toml: String::new(),
            warm_start: None,
        }
    }
}
