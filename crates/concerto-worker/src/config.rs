//! What a worker process is asked to do: the options `concerto worker`'s flags set (their help
//! says what each does), and the pace they choose.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use concerto_client::{Connector, WorkerIdentity};
use concerto_plant::NamedCondition;

/// Who sets the bench's pace.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchPace {
    /// As fast as the learner takes the transitions: the bench waits when the upload buffer is
    /// full (a simulated bench; `concerto train` and the farms).
    Learner,
    /// One 0.5 ms slot per 0.5 ms of wall clock, as a physical bench; the hand-over never waits
    /// (surplus dropped, oldest unsent first, counted); missed slot deadlines counted.
    Realtime,
}

impl BenchPace {
    pub fn name(self) -> &'static str {
        match self {
            BenchPace::Learner => "learner",
            BenchPace::Realtime => "realtime",
        }
    }
}

impl std::fmt::Display for BenchPace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for BenchPace {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "learner" => Ok(BenchPace::Learner),
            "realtime" => Ok(BenchPace::Realtime),
            _ => Err(format!("`{s}` is not a pace: learner or realtime")),
        }
    }
}

/// The bench's control period: one slot (docs/plant.md).
pub const SLOT: Duration = Duration::from_micros(500);

/// What the worker flies.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Flight {
    /// One experiment, by id.
    Experiment(String),
    /// The experiment the learner's farm needs most (`AssignWorker`), then the next when it
    /// finishes, until the farm has finished.
    Farm,
}

/// What the status is rendered as for Prometheus (text format).
pub type Render = Arc<dyn Fn() -> Vec<u8> + Send + Sync>;

/// Serves `Render` as `GET /metrics` on a bound listener. The shell provides it (the learner's
/// endpoint, `concerto_server::metrics::serve_registry`): this crate compiles no HTTP server.
pub type ServeMetrics =
    Arc<dyn Fn(tokio::net::TcpListener, Render) -> tokio::task::JoinHandle<()> + Send + Sync>;

/// Where the worker's status is served as Prometheus metrics.
#[derive(Clone)]
pub struct MetricsEndpoint {
    pub addr: SocketAddr,
    pub serve: ServeMetrics,
}

#[derive(Clone)]
pub struct WorkerConfig {
    pub connector: Connector,
    /// The learner's URL, for messages.
    pub learner: String,
    pub who: WorkerIdentity,
    pub flight: Flight,
    pub condition: Option<NamedCondition>,
    pub params: Option<PathBuf>,
    pub steps: u64,
    pub batch: usize,
    pub buffer_batches: usize,
    pub pace: BenchPace,
    pub status_file: Option<PathBuf>,
    pub metrics: Option<MetricsEndpoint>,
    pub out: Option<PathBuf>,
    pub max_in_flight: usize,
    pub poll_secs: f64,
}
