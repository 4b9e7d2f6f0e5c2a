//! `concerto`: the one binary. Each subcommand is a thin shell over the core crates.

mod args;
mod baseline;
mod bench;
mod experiment;
mod ingest_bench;
mod learner;
mod policy;
mod report;
mod simulate;
mod train;
mod warm;
mod worker;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// SAC on burn allocates per tensor op; glibc's malloc returns that memory to the kernel and page-faults
/// it back (about a quarter of an update's time). mimalloc keeps it.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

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
    /// Train the interleaved SAC policy online, learner and workers embedded in this process.
    Train(train::TrainArgs),
    /// Inspect a run's policy store: lineage, metadata, weights.
    #[command(subcommand)]
    Policy(policy::PolicyCommand),
    /// The paper's tables and figures from a directory of training runs.
    Report(report::ReportArgs),
    /// Throughput benchmarks.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
    /// Run the gRPC learner: experiments, replay, SAC, composer, policy store, checkpoints
    /// (`learner repair`: say what repairing a damaged experiment drops, and do it).
    Learner(learner::LearnerCommand),
    /// Run a simulated bench as a gRPC rollout worker of a learner's experiment.
    Worker(worker::WorkerArgs),
    /// Create an experiment on a learner or read its status.
    #[command(subcommand)]
    Experiment(experiment::ExperimentCommand),
}

impl Command {
    /// Commands whose output is read by other tools (`| head`, `| jq`): a reader that goes away
    /// ends them as it ends `cat`. The long-running roles keep Rust's default (a write error).
    fn prints_for_a_pipe(&self) -> bool {
        !matches!(
            self,
            Command::Learner(_) | Command::Worker(_) | Command::Train(_)
        )
    }
}

/// Restore SIGPIPE's default action (Rust ignores it, so `println!` to a closed pipe panics):
/// the process ends silently with the signal, like the Unix tools. Sockets are unaffected
/// (the standard library sends with MSG_NOSIGNAL).
fn end_quietly_on_a_closed_pipe() {
    #[cfg(unix)]
    // SAFETY: called once at start, before any thread is spawned; SIG_DFL is a valid handler.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("CONCERTO_LOG")
                .unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        // Colours only on a terminal: container logs and log files stay greppable.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    if cli.command.prints_for_a_pipe() {
        end_quietly_on_a_closed_pipe();
    }
    let result = match cli.command {
        Command::Simulate(a) => simulate::run(a),
        Command::Baseline(a) => baseline::run(a),
        Command::Train(a) => train::run(a),
        Command::Policy(c) => policy::run(c),
        Command::Report(a) => report::run(a),
        Command::Bench(b) => bench::run(b),
        Command::Learner(c) => learner::run(c),
        Command::Worker(a) => worker::run(a),
        Command::Experiment(c) => experiment::run(c),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
