//! Command-line arguments shared by every command that builds a bench: the condition and the plant file.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use concerto_experiment::{ComposerChoice, Limits, ResolvedRun, RunSpec, SpecError};
use concerto_plant::{BenchRealism, Condition, NamedCondition, PlantParams};
use concerto_rollout::TrainController;
use concerto_sac::ActorKind;

/// Which condition to fly, and with which plant parameters.
#[derive(Args, Debug, Clone)]
pub struct ConditionArgs {
    /// One of Table 1's conditions, or `custom` with --frequency and --amplitudes.
    #[arg(long, default_value = "40hz-standard")]
    pub condition: NamedCondition,
    /// Flapping frequency, Hz (custom condition).
    #[arg(long)]
    pub frequency: Option<f64>,
    /// Four amplitudes in degrees, A1,A2,A3,A4 (custom condition).
    #[arg(long, value_delimiter = ',')]
    pub amplitudes: Option<Vec<f64>>,
    /// Four phases in radians, P1,P2,P3,P4 (custom condition; default 0,0,π,π).
    #[arg(long, value_delimiter = ',')]
    pub phases: Option<Vec<f64>>,
    /// TOML file with a `[plant]` table of parameters and an optional `[realism]` table.
    #[arg(long)]
    pub params: Option<PathBuf>,
}

impl ConditionArgs {
    fn read(path: &Option<PathBuf>) -> Result<String> {
        match path {
            Some(p) => {
                std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))
            }
            None => Ok(String::new()),
        }
    }

    /// Fill the condition and plant fields of `spec` (the plant file is read as text).
    pub fn fill(&self, spec: &mut RunSpec) -> Result<()> {
        let four = |name: &str, v: &Option<Vec<f64>>| -> Result<Option<[f64; 4]>> {
            v.as_deref()
                .map(|v| {
                    v.try_into().map_err(|_| {
                        anyhow::anyhow!(
                            "--{name} needs exactly four comma-separated values, got {}",
                            v.len()
                        )
                    })
                })
                .transpose()
        };
        spec.condition = self.condition;
        spec.frequency_hz = self.frequency;
        spec.amplitudes_deg = four("amplitudes", &self.amplitudes)?;
        spec.phases_rad = four("phases", &self.phases)?;
        spec.plant_toml = Self::read(&self.params)?;
        Ok(())
    }

    /// Condition, parameters and realism, all validated (the run spec's own resolution).
    pub fn resolve(&self) -> Result<(Condition, PlantParams, BenchRealism)> {
        let mut spec = RunSpec::new(self.condition);
        self.fill(&mut spec)?;
        let r = spec
            .resolve(&Limits::default())
            .map_err(|e| self.explain(e))?;
        Ok((r.condition, r.params, r.realism))
    }

    /// A spec error in the words of the command line.
    pub fn explain(&self, e: SpecError) -> anyhow::Error {
        match (&self.params, e.field.starts_with("plant_toml")) {
            (Some(p), true) => anyhow::anyhow!("{}: {}", p.display(), e),
            _ => anyhow::anyhow!("{e}"),
        }
    }
}

/// Everything `concerto train` and `concerto experiment create` say about what to train: the
/// flags of a [`RunSpec`].
#[derive(Args, Debug, Clone)]
pub struct SpecArgs {
    #[command(flatten)]
    pub condition: ConditionArgs,
    /// Classical partner of the policy; `none` = pure SAC on every slot (§4.2).
    #[arg(long, default_value = "pid")]
    pub controller: TrainController,
    /// Actor network (default: the preset's).
    #[arg(long)]
    pub actor: Option<ActorKind>,
    /// Hyper-parameter preset: `default` (what works here) or `paper` (§4.1 exactly).
    #[arg(long, default_value = "default")]
    pub preset: String,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// TOML file with [sac], [rollout] and [learner] tables overriding the preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Publish SAC's actor as is: no rule-based policy composer (the §4.4 ablation).
    #[arg(long)]
    pub no_composer: bool,
    /// Rule set of the composer: `faithful` (Algorithm 2 as printed) or `guarded` (plus the
    /// drawdown guard of docs/composer.md). Default: the configuration's (faithful).
    #[arg(long, conflicts_with = "no_composer")]
    pub composer_mode: Option<ComposerChoice>,
    /// TOML file of a distribution of benches (docs/robustness.md): every worker flies its own
    /// draw, chosen by --seed and the worker's id (domain randomisation).
    #[arg(long)]
    pub realism: Option<PathBuf>,
    /// Start from a stored policy's actor instead of random weights (docs/sim-to-bench.md): a run
    /// or experiment directory, or a `policy export` .safetensors file, with `@VERSION` (default:
    /// the latest). The actor only is carried. Read by the process that creates the experiment
    /// (the learner, for `experiment create`).
    #[arg(long, value_name = "SOURCE[@VERSION]")]
    pub from: Option<String>,
    /// With --from: start from the mean of this many versions ending at VERSION.
    #[arg(long, default_value_t = 1, requires = "from")]
    pub average: u64,
}

impl SpecArgs {
    pub fn to_spec(&self) -> Result<RunSpec> {
        let mut spec = RunSpec::new(self.condition.condition);
        self.condition.fill(&mut spec)?;
        spec.controller = self.controller;
        spec.actor = self.actor;
        spec.preset = self.preset.clone();
        spec.seed = self.seed;
        spec.config_toml = ConditionArgs::read(&self.config)?;
        spec.realism_toml = ConditionArgs::read(&self.realism)?;
        spec.composer = match (self.no_composer, self.composer_mode) {
            (true, _) => ComposerChoice::None,
            (false, Some(c)) => c,
            (false, None) => ComposerChoice::Config,
        };
        spec.warm_start = self
            .from
            .as_deref()
            .map(|f| crate::warm::parse_source(f, self.average))
            .transpose()?;
        Ok(spec)
    }

    /// The spec, resolved; errors name the flag's file where there is one.
    pub fn resolve(&self, limits: &Limits) -> Result<ResolvedRun> {
        let spec = self.to_spec()?;
        spec.resolve(limits)
            .map_err(|e| match (&self.config, &self.realism) {
                (Some(p), _) if e.field.starts_with("config_toml") => {
                    anyhow::anyhow!("{}: {}", p.display(), e)
                }
                (_, Some(p)) if e.field == "realism_toml" => {
                    anyhow::anyhow!("{}: {}", p.display(), e)
                }
                _ => self.condition.explain(e),
            })
    }
}

/// How to reach a learner: its URL, and optionally a bearer token and TLS.
#[derive(Args, Debug, Clone)]
pub struct ConnectArgs {
    /// Learner URL: http://host:port, or https://host:port with --tls-ca.
    #[arg(long)]
    pub learner: String,
    /// File whose first line is the bearer token the learner expects (`learner --token-file`).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// PEM certificate of the CA that signed the learner's certificate (TLS).
    #[arg(long)]
    pub tls_ca: Option<PathBuf>,
    /// Name to check the learner's certificate against (default: the URL's host).
    #[arg(long)]
    pub tls_domain: Option<String>,
}

impl ConnectArgs {
    pub fn connector(&self) -> Result<concerto_client::Connector> {
        let cfg = concerto_client::ClientConfig::new(&self.learner).with_files(
            self.token_file.as_deref(),
            self.tls_ca.as_deref(),
            self.tls_domain.clone(),
        )?;
        Ok(concerto_client::Connector::new(&cfg)?)
    }
}
