//! `concerto worker`: its flags, made a concerto-worker `WorkerConfig` (docs/deploy.md,
//! docs/realtime.md).

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use clap::Args;
use concerto_client::WorkerIdentity;
use concerto_worker::{BenchPace, Flight, MetricsEndpoint, WorkerConfig};

use crate::args::ConnectArgs;

#[derive(Args, Debug)]
pub struct WorkerArgs {
    #[command(flatten)]
    pub connect: ConnectArgs,
    /// Experiment id (from `concerto experiment create`).
    #[arg(long, required_unless_present = "farm", conflicts_with = "farm")]
    pub experiment: Option<String>,
    /// Fly the experiment the learner's farm needs most (`AssignWorker`), move on to the next when
    /// it finishes, exit 0 when the farm has finished.
    #[arg(long)]
    pub farm: bool,
    /// A fixed worker id, for a bench that wants a number. Without it the worker registers by
    /// name and the learner gives the name an id (kept: a restart resumes its sequence).
    #[arg(long, conflicts_with = "worker_name")]
    pub worker_id: Option<u32>,
    /// The name to register [default: this host's name, so every compose or swarm replica differs].
    #[arg(long)]
    pub worker_name: Option<String>,
    /// Check that the experiment trains on this condition. The bench is built from the
    /// experiment's own spec (condition, custom fields, plant), which the learner sends.
    #[arg(long)]
    pub condition: Option<concerto_plant::NamedCondition>,
    /// A TOML file with a `[plant]` table and an optional `[realism]` table to fly instead of the
    /// experiment's plant: a bench that differs from the learner's spec on purpose.
    #[arg(long)]
    pub params: Option<PathBuf>,
    /// Env steps (0.5 ms each) to run, then flush, write the summary and exit; 0 = run until SIGTERM.
    #[arg(long, default_value_t = 0)]
    pub steps: u64,
    /// Transitions per batch.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Unacknowledged batches kept for resending; beyond it the bench waits (`--pace learner`)
    /// or the oldest batch never sent is dropped (`--pace realtime`).
    #[arg(long, default_value_t = 1024)]
    pub buffer_batches: usize,
    /// Who sets the pace: the learner (the bench waits for it) or the wall clock (0.5 ms per
    /// slot; the bench never waits, surplus batches are dropped and counted).
    /// [possible values: learner, realtime]
    #[arg(long, default_value_t = BenchPace::Learner)]
    pub pace: BenchPace,
    /// Shorthand for `--pace realtime`.
    #[arg(long, conflicts_with = "pace")]
    pub realtime: bool,
    /// Write a JSON status (acknowledged, pending and dropped counts, missed deadlines, buffer
    /// fill, versions, reconnects) here, refreshed after every acknowledgement and every 250 ms.
    #[arg(long)]
    pub status_file: Option<PathBuf>,
    /// Serve the same status as Prometheus metrics on this address (e.g. 127.0.0.1:9101).
    #[arg(long)]
    pub metrics: Option<std::net::SocketAddr>,
    /// Write summary.json (same keys as `concerto train`) here at the end of a bounded run.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Unacknowledged batches in flight while connected. With `--pace learner` this paces the
    /// bench to the learner (the update-to-data ratio), like the embedded run; with `realtime`
    /// the rest waits in the buffer.
    #[arg(long, default_value_t = 4)]
    pub max_in_flight: usize,
    /// Seconds between polls of the latest policy version (acks also announce new versions).
    #[arg(long, default_value_t = 0.25)]
    pub poll_secs: f64,
}

/// Who this worker registers as: `--worker-id`, else `--worker-name`, else the host name.
fn identity(a: &WorkerArgs) -> Result<WorkerIdentity> {
    if let Some(id) = a.worker_id {
        return Ok(WorkerIdentity::Id(id));
    }
    if let Some(n) = &a.worker_name {
        return Ok(WorkerIdentity::Name(n.clone()));
    }
    let host = gethostname::gethostname()
        .to_string_lossy()
        .trim()
        .to_string();
    anyhow::ensure!(
        !host.is_empty(),
        "this host has no name to register with: pass --worker-name or --worker-id"
    );
    Ok(WorkerIdentity::Name(host))
}

pub fn run(a: WorkerArgs) -> Result<()> {
    let flight = match (&a.experiment, a.farm) {
        (Some(id), false) => Flight::Experiment(id.clone()),
        _ => Flight::Farm,
    };
    let cfg = WorkerConfig {
        connector: a.connect.connector()?,
        learner: a.connect.learner.clone(),
        who: identity(&a)?,
        flight,
        condition: a.condition,
        params: a.params,
        steps: a.steps,
        batch: a.batch,
        buffer_batches: a.buffer_batches,
        pace: if a.realtime {
            BenchPace::Realtime
        } else {
            a.pace
        },
        status_file: a.status_file,
        metrics: a.metrics.map(|addr| MetricsEndpoint {
            addr,
            serve: Arc::new(|listener, render| {
                tokio::spawn(concerto_server::metrics::serve_registry(listener, render))
            }),
        }),
        out: a.out,
        max_in_flight: a.max_in_flight,
        poll_secs: a.poll_secs,
    };
    Ok(concerto_worker::run(cfg, crate::learner::terminated())?)
}
