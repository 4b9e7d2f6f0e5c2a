//! The learner over gRPC (`concerto.v1`): `concerto learner`, `concerto experiment` (its client
//! commands) and `concerto bench ingest`; the worker role is `crate::worker`. Thin: an experiment is
//! `concerto-experiment`'s `Session`, exactly as in the embedded `concerto train`.
//!
//! The learner: `server.rs` (setup and bounds) → one file per gRPC service
//! (`experiment_service.rs`, `learner_service.rs`, `policy_service.rs`; `standard.rs`: health and reflection) → `registry/` (experiments
//! by id, creation, restoration) → `core/` (one thread per experiment around its `Session`) →
//! `concerto-persist` on disk (write-ahead log, checkpoints, JSON files); `repair.rs` is
//! `concerto learner repair`.

mod auth;
mod core;
pub mod experiment;
mod experiment_service;
mod identity;
pub mod ingest_bench;
mod learner_service;
mod limits;
pub mod metrics;
mod policy_service;
mod registry;
pub mod repair;
pub mod server;
pub mod spec_proto;
mod standard;

type BoxStream<T> =
    std::pin::Pin<Box<dyn tokio_stream::Stream<Item = Result<T, tonic::Status>> + Send + 'static>>;
