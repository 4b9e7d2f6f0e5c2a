//! How the learner serves: the options `concerto learner`'s flags set.

use std::net::SocketAddr;
use std::path::PathBuf;

use concerto_persist::Fsync;

/// How the learner serves: every bound and option `concerto learner`'s flags set (their help
/// says what each does).
#[derive(Debug, Clone)]
pub struct ServerOptions {
    /// The address being served (for the log line; the listener is bound by the caller).
    pub listen: SocketAddr,
    /// Data directory: experiments, their policy stores, checkpoints and write-ahead logs.
    pub data: PathBuf,
    /// Prometheus text endpoint address (off if not given).
    pub metrics: Option<SocketAddr>,
    /// Seconds between checkpoints (also written on SIGTERM / Ctrl-C).
    pub checkpoint_secs: f64,
    /// Do not write the write-ahead log (a kill -9 then loses what was acknowledged since the last checkpoint).
    pub no_wal: bool,
    /// When the write-ahead log is forced to the disk: `always` (before every acknowledgement: an
    /// acknowledged batch survives a power cut), `interval` (within a second), `never` (when the
    /// OS likes). A process crash loses nothing acknowledged in any mode.
    pub fsync: Fsync,
    /// PEM certificate (chain) to serve TLS with; clients then use https:// and --tls-ca.
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    pub tls_key: Option<PathBuf>,
    /// File whose first line is the bearer token every call must carry (health and reflection
    /// excepted); a call without it is answered UNAUTHENTICATED.
    pub token_file: Option<PathBuf>,
    /// A connection from which no byte arrives for this long is closed, and a push stream with no
    /// batch for this long is ended.
    pub idle_timeout_secs: u64,
    /// HTTP/2 keep-alive: ping every this many seconds, drop a peer that does not answer within it.
    pub keepalive_secs: u64,
    /// HTTP/2 MAX_CONCURRENT_STREAMS of every connection.
    pub max_streams_per_connection: u32,
    /// A worker's lease on its id lasts this long after its last stored unary push (an open push
    /// stream holds it for as long as it is open; a registration alone holds nothing); meanwhile
    /// another process registering that id is refused. Also how long a name that never
    /// delivered a batch is kept when the names table is full.
    pub lease_secs: u64,
    /// HTTP/2 flow-control window of one stream, KiB; a connection's window is this times
    /// `--max-streams-per-connection`, so that streams waiting for the decode budget never hold
    /// the window of the stream being received. Larger: faster single large pushes over links
    /// with a long round trip, more bytes buffered per connection.
    pub stream_window_kib: u32,
    /// Learner-wide MiB of request messages being received and decoded at once.
    pub decode_budget_mib: usize,
    /// Experiments this learner holds at most (failed and damaged ones included); a create beyond
    /// it is RESOURCE_EXHAUSTED. Each running experiment costs a thread and its replay ring.
    pub max_experiments: usize,
    /// Largest replay ring one experiment may ask for, MiB.
    pub max_replay_mib: u64,
}
