//! `concerto-experiment`: the experiment core that `concerto train` (embedded, one process) and the
//! learner service (one thread per experiment) share.
//!
//! * [`RunSpec`]: the one description of an experiment (condition, controller, preset, actor,
//!   composer, seed, TOML overrides); serde, so flags, the protocol and `experiment.json` convert to
//!   and from it.
//! * [`RunSpec::resolve`]: every `validate()` of the core plus the size bounds of [`Limits`]; pure.
//! * [`Session`]: the learner, the ledger, the benches' reports and the one order of a step.
//! * [`LocalBenches`]: the embedded run's benches and its bench loop, around a `Session`.
//! * [`Summary`]: summary.json, the same keys for both runs; [`MetricsRow`]: a metrics.csv row.
//! * [`improvement`]: the paper's 1 − cost / baseline, the one formula every table uses.
//! * [`parse_farm`]: a farm file's experiments (entries and matrices of RunSpecs).
//!
//! No I/O, no async, no clock: the shells own files, sockets and time.

mod baseline;
mod error;
mod farm;
mod host;
mod improvement;
mod local;
mod metrics_row;
pub mod paper;
mod resolve;
mod robustness;
mod session;
mod spec;
mod summary;
mod warm_start;

pub use baseline::classical_episode;
pub use error::SpecError;
pub use farm::{FarmEntry, FarmError, parse_farm};
pub use host::HostContract;
pub use improvement::{improvement, improvement_pct};
pub use local::{Flown, LocalBenches};
pub use metrics_row::MetricsRow;
pub use resolve::{Limits, ResolvedRun, RunConfig, parse_benches, replay_bytes, truncate};
pub use robustness::{BenchScore, RobustnessError, score_on_benches};
pub use session::{
    Ack, BatchIn, Effects, Session, SessionBook, SessionError, SessionStatus, Taken, WorkerReport,
    train_together,
};
pub use spec::{ComposerChoice, RunSpec, WarmStart};
pub use summary::{Aggregate, Summary};
pub use warm_start::{EXPERIMENT_PREFIX, WarmActor, WarmStartError};
