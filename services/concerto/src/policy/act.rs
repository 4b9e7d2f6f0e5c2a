//! `concerto policy act DIR VERSION --obs FILE.csv`: the actions the Rust `Policy` gives for each
//! observation row, the reference an ONNX runtime, a Python host or any other implementation of the
//! actor is checked against (docs/bench-host.md).

use std::io::{BufWriter, Write};
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Args;
use rand::SeedableRng;
use rand::rngs::StdRng;

use super::load_policy_averaged;

#[derive(Args, Debug)]
pub struct ActArgs {
    /// A run directory, a learner's experiment directory or a policy store.
    pub dir: PathBuf,
    /// The version (0 = the latest).
    pub version: u64,
    /// CSV of observations, one row of obs_dim numbers each (a first line that is not numbers is
    /// a header and skipped; a `concerto simulate --trace` file is not this: take its obs columns).
    #[arg(long)]
    pub obs: PathBuf,
    /// Sample tanh(μ + σ·ε) instead of the deterministic tanh(μ), ε from `--seed`, row by row.
    #[arg(long)]
    pub stochastic: bool,
    #[arg(long, default_value_t = 0, requires = "stochastic")]
    pub seed: u64,
    /// Write the actions here instead of standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Act with the mean of the weights of this many versions ending at VERSION (as `policy
    /// export --average` and `train --from --average` take it); 1 = the version itself.
    #[arg(long, default_value_t = 1)]
    pub average: u64,
}

/// The observation rows of `text`: numbers separated by commas, `obs_dim` per row.
fn parse_rows(text: &str, obs_dim: usize, file: &str) -> Result<Vec<Vec<f32>>> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let parsed: Result<Vec<f32>, _> =
            line.split(',').map(|v| v.trim().parse::<f32>()).collect();
        match parsed {
            Ok(row) if row.len() == obs_dim => rows.push(row),
            Ok(row) => bail!(
                "{file}:{}: {} values, the policy's observation has {obs_dim}",
                i + 1,
                row.len()
            ),
            Err(_) if i == 0 => continue,
            Err(e) => bail!("{file}:{}: not a number ({e})", i + 1),
        }
    }
    Ok(rows)
}

pub fn run(a: ActArgs) -> Result<()> {
    let stored = load_policy_averaged(&a.dir, a.version, a.average)?;
    let policy = &stored.policy;
    let spec = policy.spec();
    let text = std::fs::read_to_string(&a.obs)
        .with_context(|| format!("cannot read {}", a.obs.display()))?;
    let rows = parse_rows(&text, spec.layout.obs_dim(), &a.obs.display().to_string())?;
    let mut out: Box<dyn Write> = match &a.out {
        Some(p) => Box::new(BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        )),
        None => Box::new(BufWriter::new(std::io::stdout().lock())),
    };
    let header: Vec<String> = (0..spec.act_dim).map(|k| format!("a{k}")).collect();
    writeln!(out, "{}", header.join(","))?;
    let mut rng = StdRng::seed_from_u64(a.seed);
    let mut action = vec![0.0f32; spec.act_dim];
    for (r, obs) in rows.iter().enumerate() {
        let noise = a.stochastic.then_some(&mut rng);
        policy
            .act_into(obs, noise, &mut action)
            .with_context(|| format!("row {}", r + 1))?;
        // `{}` prints the shortest decimal that parses back to the same f32.
        let cols: Vec<String> = action.iter().map(|v| v.to_string()).collect();
        writeln!(out, "{}", cols.join(","))?;
    }
    out.flush()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_parse_with_or_without_a_header_and_bad_rows_say_where() {
        let rows = parse_rows("o0,o1\n1,2\n\n 3 , 4\n", 2, "f").unwrap();
        assert_eq!(rows, vec![vec![1.0, 2.0], vec![3.0, 4.0]]);
        assert_eq!(parse_rows("1,2\n", 2, "f").unwrap().len(), 1);
        let e = parse_rows("1,2\n1,2,3\n", 2, "f").unwrap_err().to_string();
        assert!(e.contains("f:2: 3 values"), "{e}");
        let e = parse_rows("1,2\n1,x\n", 2, "f").unwrap_err().to_string();
        assert!(e.contains("f:2: not a number"), "{e}");
    }
}
