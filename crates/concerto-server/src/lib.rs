//! The learner server (`concerto.v1` over gRPC): what `concerto learner` runs. Thin: an experiment
//! is concerto-experiment's `Session`, exactly as in the embedded `concerto train`; the farm's
//! rules are concerto-farm's, the files concerto-persist's and concerto-store's.
//!
//! [`serve`] (`server.rs`: setup and bounds) → one file per gRPC service
//! (`experiment_service.rs`, `learner_service.rs`, `policy_service.rs`; `standard.rs`: health and
//! reflection), layers for the token (`auth.rs`) and the decode budget (`limits/`) →
//! `registry/` (experiments by id, creation, restoration) → `core/` (one thread per experiment
//! around its `Session`, its effects on the log and the store, recovery) → concerto-persist on
//! disk. [`repair`] checks a stopped learner's experiment and repairs it; [`metrics`] is the
//! Prometheus registry and the `/metrics` endpoint.

mod auth;
mod core;
mod error;
mod experiment_service;
mod identity;
mod learner_service;
mod limits;
pub mod metrics;
mod options;
mod policy_service;
mod registry;
pub mod repair;
mod server;
mod standard;

use std::sync::Arc;

use concerto_experiment::{WarmActor, WarmStart};
use concerto_store::PolicyStore;

pub use error::ServerError;
pub use options::ServerOptions;
pub use server::{MAX_MESSAGE, serve};

/// Reads the actor a `CreateExperiment`'s warm start names: a path on the learner's machine, or,
/// with the store given, one of the learner's own experiments (`experiment:ID`). The shell
/// provides it (the binary's `warm.rs`): the learner does not know the file formats a source
/// may have.
pub type ReadWarm =
    Arc<dyn Fn(&WarmStart, Option<&PolicyStore>) -> Result<WarmActor, String> + Send + Sync>;

type BoxStream<T> =
    std::pin::Pin<Box<dyn tokio_stream::Stream<Item = Result<T, tonic::Status>> + Send + 'static>>;
