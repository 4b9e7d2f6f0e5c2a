//! Command-line arguments shared by every command that builds a bench: the condition and the plant file.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use concerto_plant::{BenchRealism, Condition, NamedCondition, PlantFile, PlantParams};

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

fn four(name: &str, v: &[f64]) -> Result<[f64; 4]> {
    v.try_into().map_err(|_| {
        anyhow::anyhow!(
            "--{name} needs exactly four comma-separated values, got {}",
            v.len()
        )
    })
}

impl ConditionArgs {
    pub fn condition(&self) -> Result<Condition> {
        match self.condition.condition() {
            Some(c) => {
                if self.frequency.is_some() || self.amplitudes.is_some() || self.phases.is_some() {
                    bail!(
                        "--frequency/--amplitudes/--phases apply to `--condition custom` only (got `{}`)",
                        self.condition
                    );
                }
                Ok(c)
            }
            None => {
                let f = self
                    .frequency
                    .context("`--condition custom` needs --frequency HZ")?;
                let a = self
                    .amplitudes
                    .as_deref()
                    .context("`--condition custom` needs --amplitudes A1,A2,A3,A4")?;
                let p = self
                    .phases
                    .as_deref()
                    .map(|p| four("phases", p))
                    .transpose()?;
                Ok(Condition::custom(f, four("amplitudes", a)?, p)?)
            }
        }
    }

    pub fn plant_file(&self) -> Result<PlantFile> {
        let Some(path) = &self.params else {
            return Ok(PlantFile::default());
        };
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let file: PlantFile = toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message()))?;
        file.plant
            .validate()
            .with_context(|| format!("{}: [plant]", path.display()))?;
        file.realism
            .validate()
            .with_context(|| format!("{}: [realism]", path.display()))?;
        Ok(file)
    }

    /// Condition, parameters and realism, all validated.
    pub fn resolve(&self) -> Result<(Condition, PlantParams, BenchRealism)> {
        let c = self.condition()?;
        let f = self.plant_file()?;
        Ok((c, f.plant, f.realism))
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
