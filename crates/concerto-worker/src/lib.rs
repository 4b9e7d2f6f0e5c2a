//! The worker role (`concerto worker`): a simulated bench feeding a remote learner through
//! concerto-client, for one experiment or for a farm ([`run`] with a [`WorkerConfig`]).
//!
//! The bench loop (`Worker::step`) runs on its own std thread and never waits on the network inside a
//! slot: new policies are swapped in between slots (an atomic version check, then a mutex take), and
//! finished batches go to the async side through a bounded channel. The async side keeps every batch
//! until the learner acknowledges it, reconnects with jittered exponential backoff, and resends what
//! is unacknowledged; the learner's (worker id, sequence) ledger makes a resend count once.
//!
//! Who sets the pace (`--pace`): `learner` (the default, for a simulated bench whose time can
//! wait) runs the slots as fast as the learner takes their transitions — when `--buffer-batches`
//! are unacknowledged the bench waits between slots; `realtime` (`--realtime`) runs one 0.5 ms slot
//! per 0.5 ms of wall clock, as a physical bench would, counts every missed slot deadline, and
//! never waits for the learner: a surplus batch is dropped, oldest unsent first, and counted
//! (docs/realtime.md).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

mod bench;
mod config;
mod error;
mod experiment_bench;
mod fly;
mod status;
mod summary;

pub use config::{BenchPace, Flight, MetricsEndpoint, Render, SLOT, ServeMetrics, WorkerConfig};
use error::Result;
pub use error::WorkerError;
use fly::run_experiment;

/// Connect-and-register attempts before giving up on an unreachable learner (about 5 minutes).
pub(crate) const REGISTER_ATTEMPTS: u32 = 62;

/// Fly what `a` says until it ends, or until `terminated` resolves (SIGTERM: the bench stops
/// first, then what it made is flushed).
pub fn run(
    a: WorkerConfig,
    terminated: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<()> {
    if a.batch < 1 {
        return Err(WorkerError::Invalid("--batch must be at least 1".into()));
    }
    if a.buffer_batches < 1 {
        return Err(WorkerError::Invalid(
            "--buffer-batches must be at least 1".into(),
        ));
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    rt.block_on(run_async(a, terminated))
}

/// How long a farm worker waits before asking again when no experiment is running.
const FARM_POLL: Duration = Duration::from_secs(2);

async fn run_async(
    a: WorkerConfig,
    terminated: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<()> {
    let (connector, who) = (&a.connector, &a.who);
    let term = Arc::new(AtomicBool::new(false));
    {
        let term = term.clone();
        tokio::spawn(async move {
            terminated.await;
            term.store(true, Ordering::Relaxed);
        });
    }
    if let Flight::Experiment(id) = &a.flight {
        return run_experiment(&a, connector, who, id, &term).await;
    }
    let mut attempt = 0;
    while !term.load(Ordering::Relaxed) {
        let assigned = match connector.connect().await {
            Ok(c) => c.assign().await,
            Err(e) => Err(e),
        };
        match assigned {
            Ok((Some(id), _)) => {
                attempt = 0;
                tracing::info!(experiment = %id, "farm: assigned");
                run_experiment(&a, connector, who, &id, &term).await?;
            }
            Ok((None, true)) => {
                println!("the farm has finished: every experiment reached its max_env_steps");
                return Ok(());
            }
            Ok((None, false)) => tokio::time::sleep(FARM_POLL).await,
            Err(e) if e.is_permanent() || attempt + 1 >= REGISTER_ATTEMPTS => {
                return Err(WorkerError::Learner {
                    learner: a.learner.clone(),
                    who: who.to_string(),
                    source: e,
                });
            }
            Err(e) => {
                tracing::info!("farm: {e}; retrying");
                tokio::time::sleep(concerto_client::backoff(attempt)).await;
                attempt += 1;
            }
        }
    }
    Ok(())
}
