//! The rollout worker role (paper §3.2, Algorithm 1, and §3.4): a bench, the time-interleaved slot
//! scheduler, the classical controller and a local copy of the policy; it turns slots into SAC
//! transitions. The embedded `concerto train` and the gRPC worker run this same code.
//!
//! Architecture invariant: no I/O, no clock, no async. Where transitions go and where policies come
//! from is the caller's business (it hands batches on and calls [`Worker::set_policy`]).

mod config;
mod error;
mod flight;
mod observation;
mod worker;

pub use config::{ClassicalPartner, RolloutConfig, TrainController};
pub use error::RolloutError;
pub use flight::Flight;
pub use observation::ObservationBuilder;
// One transition is concerto-policy's (a bench host builds them too); re-exported.
pub use concerto_policy::Transition;
pub use worker::{SlotReport, Worker, build_loop, evaluate};
