//! `concerto-client`: what a bench host links to train with a concerto learner — the simulated
//! bench of `concerto worker` and a real bench controller alike.
//!
//! * [`ClientConfig`] / [`Connector`]: the learner's URL, optional TLS (a CA to trust, the server
//!   name) and an optional bearer token sent with every call; deadlines on every call.
//! * [`LearnerClient`]: register a worker id (learn the run configuration and the last
//!   acknowledged sequence), read the latest policy version, download a policy (checked chunk by
//!   chunk, then built into a plain-f32 [`concerto_policy::Policy`] for local inference), read an
//!   experiment's status.
//! * [`PolicySlot`] + [`watch_policies`]: keep a local policy at the learner's latest version; the
//!   control loop swaps it in between slots without waiting on the network.
//! * [`Uploader`]: stream transition batches (cut by concerto-policy's [`Batcher`]), keep every
//!   unacknowledged one, reconnect with jittered exponential backoff and resend what the learner
//!   does not have; the learner's (worker id, sequence) ledger makes a resend count once. When
//!   the learner falls behind and the buffer is full, the oldest batch never sent is dropped and
//!   counted ([`Surplus::DropOldest`], the default: the host never waits) or the host waits
//!   ([`Surplus::Wait`]). [`HandOver`] is the control loop's side of that channel.
//! * [`SlotClock`]: a control loop paced to the wall clock, counting missed slot deadlines.
//!
//! Links no burn, sled, SAC, composer or learner: the policy it runs and the batches it cuts are
//! concerto-policy's plain values.
//!
//! Errors are [`ClientError`]; [`ClientError::is_permanent`] tells a refusal that a retry cannot fix
//! (unknown experiment, bad input, wrong credentials) from a learner that is away.

mod config;
mod connection;
mod error;
mod hand_over;
mod held;
mod lag;
mod policy_watch;
mod sequence;
mod slot_clock;
mod uploader;

/// What cuts a host's transitions into [`Batch`]es (one policy version each, metrics attached).
pub use concerto_policy::Batcher;
pub use config::{ClientConfig, ClientTls, read_token};
pub use connection::{Connector, LearnerClient, Registration, WorkerIdentity, backoff};
pub use error::ClientError;
pub use hand_over::{HandOver, HandOverDrops};
pub use policy_watch::{PolicySlot, watch_policies};
pub use slot_clock::SlotClock;
pub use uploader::{Batch, Surplus, UploadConfig, UploadStatus, Uploader};

/// The generated protocol, for callers that need a message type (experiment status, spec).
pub use concerto_proto::v1;
