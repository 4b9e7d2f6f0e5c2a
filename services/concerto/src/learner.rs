//! `concerto learner`: the gRPC learner of concerto-server on the flags' options (docs/service.md);
//! `concerto learner repair`: check a stopped learner's experiment for damage, say what repairing
//! it drops, and (with `--yes`) repair it.

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use concerto_persist::Fsync;
use concerto_server::{ServerOptions, repair};

/// `concerto learner [repair]`.
#[derive(Args, Debug)]
#[command(subcommand_negates_reqs = true, args_conflicts_with_subcommands = true)]
pub struct LearnerCommand {
    #[command(subcommand)]
    pub action: Option<LearnerAction>,
    #[command(flatten)]
    pub serve: LearnerArgs,
}

#[derive(Subcommand, Debug)]
pub enum LearnerAction {
    /// Check a stopped learner's experiment for damage, say what repairing it drops, and (with
    /// --yes) repair it.
    Repair(RepairArgs),
}

#[derive(Args, Debug)]
pub struct RepairArgs {
    /// The learner's data directory (the learner must not be running on it).
    #[arg(long)]
    pub data: PathBuf,
    /// The damaged experiment's id.
    #[arg(long)]
    pub experiment: String,
    /// Apply the repair (without it, only say what it would drop).
    #[arg(long)]
    pub yes: bool,
}

#[derive(Args, Debug, Clone)]
pub struct LearnerArgs {
    /// gRPC listen address.
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Data directory: experiments, their policy stores, checkpoints and write-ahead logs.
    #[arg(long, required = true)]
    pub data: Option<PathBuf>,
    /// Prometheus text endpoint address (off if not given).
    #[arg(long)]
    pub metrics: Option<SocketAddr>,
    /// Seconds between checkpoints (also written on SIGTERM / Ctrl-C).
    #[arg(long, default_value_t = 60.0)]
    pub checkpoint_secs: f64,
    /// Do not write the write-ahead log (a kill -9 then loses what was acknowledged since the last checkpoint).
    #[arg(long)]
    pub no_wal: bool,
    /// When the write-ahead log is forced to the disk: `always` (before every acknowledgement: an
    /// acknowledged batch survives a power cut), `interval` (within a second), `never` (when the
    /// OS likes). A process crash loses nothing acknowledged in any mode.
    #[arg(long, default_value_t = Fsync::Interval)]
    pub fsync: Fsync,
    /// PEM certificate (chain) to serve TLS with; clients then use https:// and --tls-ca.
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// File whose first line is the bearer token every call must carry (health and reflection
    /// excepted); a call without it is answered UNAUTHENTICATED.
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// A connection from which no byte arrives for this long is closed, and a push stream with no
    /// batch for this long is ended.
    #[arg(long, default_value_t = 300)]
    pub idle_timeout_secs: u64,
    /// HTTP/2 keep-alive: ping every this many seconds, drop a peer that does not answer within it.
    #[arg(long, default_value_t = 30)]
    pub keepalive_secs: u64,
    /// HTTP/2 MAX_CONCURRENT_STREAMS of every connection.
    #[arg(long, default_value_t = 64)]
    pub max_streams_per_connection: u32,
    /// A worker's lease on its id lasts this long after its last stored unary push (an open push
    /// stream holds it for as long as it is open; a registration alone holds nothing); meanwhile
    /// another process registering that id is refused. Also how long a name that never
    /// delivered a batch is kept when the names table is full.
    #[arg(long, default_value_t = 30)]
    pub lease_secs: u64,
    /// HTTP/2 flow-control window of one stream, KiB; a connection's window is this times
    /// `--max-streams-per-connection`, so that streams waiting for the decode budget never hold
    /// the window of the stream being received. Larger: faster single large pushes over links
    /// with a long round trip, more bytes buffered per connection.
    #[arg(long, default_value_t = 64)]
    pub stream_window_kib: u32,
    /// Learner-wide MiB of request messages being received and decoded at once.
    #[arg(long, default_value_t = 256)]
    pub decode_budget_mib: usize,
    /// Experiments this learner holds at most (failed and damaged ones included); a create beyond
    /// it is RESOURCE_EXHAUSTED. Each running experiment costs a thread and its replay ring.
    #[arg(long, default_value_t = 256)]
    pub max_experiments: usize,
    /// Largest replay ring one experiment may ask for, MiB.
    #[arg(long, default_value_t = 2048)]
    pub max_replay_mib: u64,
}

impl LearnerArgs {
    /// The flags of `concerto learner --data DATA`, every other one at its default (the defaults
    /// live in the flags alone).
    pub fn with_data(data: &std::path::Path) -> Result<LearnerArgs> {
        #[derive(clap::Parser)]
        struct Only {
            #[command(flatten)]
            serve: LearnerArgs,
        }
        let data = data.as_os_str().to_owned();
        Ok(
            <Only as clap::Parser>::try_parse_from(["learner".into(), "--data".into(), data])?
                .serve,
        )
    }

    /// The server's options of these flags.
    pub fn options(&self) -> Result<ServerOptions> {
        let a = self.clone();
        Ok(ServerOptions {
            listen: a.listen,
            data: a.data.clone().context("--data is required")?,
            metrics: a.metrics,
            checkpoint_secs: a.checkpoint_secs,
            no_wal: a.no_wal,
            fsync: a.fsync,
            tls_cert: a.tls_cert,
            tls_key: a.tls_key,
            token_file: a.token_file,
            idle_timeout_secs: a.idle_timeout_secs,
            keepalive_secs: a.keepalive_secs,
            max_streams_per_connection: a.max_streams_per_connection,
            lease_secs: a.lease_secs,
            stream_window_kib: a.stream_window_kib,
            decode_budget_mib: a.decode_budget_mib,
            max_experiments: a.max_experiments,
            max_replay_mib: a.max_replay_mib,
        })
    }
}

/// Resolves when the process is asked to stop (SIGTERM, Ctrl-C).
pub async fn terminated() {
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(s) => s,
                Err(_) => return std::future::pending().await,
            };
        tokio::select! {
            _ = term.recv() => {},
            _ = tokio::signal::ctrl_c() => {},
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

pub fn run(c: LearnerCommand) -> Result<()> {
    match c.action {
        Some(LearnerAction::Repair(r)) => run_repair(&r),
        None => serve(&c.serve),
    }
}

fn serve(a: &LearnerArgs) -> Result<()> {
    let opts = a.options()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(a.listen)
            .await
            .with_context(|| format!("cannot listen on {}", a.listen))?;
        Ok(concerto_server::serve(opts, crate::warm::reader(), listener, terminated()).await?)
    })
}

fn run_repair(a: &RepairArgs) -> Result<()> {
    let id = &a.experiment;
    let found = repair::inspect(&a.data, id)?;
    if found.is_clean() {
        println!("experiment `{id}`: no damage found");
        return Ok(());
    }
    for f in found.fixes() {
        println!("{f}");
    }
    if !found.beyond().is_empty() {
        for b in found.beyond() {
            println!("{b}\n  repair: not possible in place (there is no other copy of it)");
        }
        bail!(
            "experiment `{id}` cannot be repaired in place: restore its directory from a backup, or delete {} to drop it",
            found.dir().display()
        );
    }
    if !a.yes {
        println!("nothing changed: run again with --yes to apply");
        return Ok(());
    }
    found.apply().context("repairing")?;
    println!("experiment `{id}` repaired: the learner serves it at its next start");
    Ok(())
}
