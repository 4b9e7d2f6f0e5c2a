//! `concerto`: the one binary. Each subcommand is a thin shell over the core crates.

mod args;
mod baseline;
mod bench;
mod paper;
mod simulate;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "concerto",
    version,
    about = "ConcertoRL: time-interleaved RL control of a direct-drive tandem-wing bench"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one classical-controller episode on the simulated bench and print its scores.
    Simulate(simulate::SimulateArgs),
    /// Reproduce the PID-only cells of Table 3 and the PI/PD cells of Table 4.
    Baseline(baseline::BaselineArgs),
    /// Throughput benchmarks.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Baseline(a) => baseline::run(a),
        Command::Bench(b) => bench::run(b),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
