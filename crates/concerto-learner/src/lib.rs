//! The learner role: it takes transitions from any number of workers into SAC's replay, runs the
//! updates owed by the update-to-data ratio, and publishes policy versions through one step —
//! [`Learner::maybe_publish`] — where the rule-based policy composer (Algorithm 2) decides what is
//! published. The embedded `concerto train` and the gRPC learner run this same code.
//!
//! Architecture invariant: no I/O, no clock, no async. Publications are values; storing them (sled)
//! and sending them (gRPC) is the service's job. So are checkpoints: [`Learner::checkpoint`] returns a
//! value and [`Learner::restore`] takes one.

mod error;
mod learner;
mod lineage;
mod resume;

pub use error::LearnerError;
pub use learner::{GROUP_LIMIT, Learner, LearnerConfig, Pace, PaceStats, Publication};
pub use lineage::{Lineage, WarmSource};
pub use resume::{Admission, LearnerCheckpoint, LearnerCounters, Ledger, WorkerEntry};
// The wire's flat batch and its validation are concerto-policy's (shared with the protocol crate).
pub use concerto_policy::FlatBatch;
