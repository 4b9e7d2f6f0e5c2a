//! The distributed roles over gRPC (`concerto.v1`): `concerto learner`, `concerto worker`,
//! `concerto experiment`, and `concerto bench ingest`. Thin: the learning is `concerto-learner`'s and
//! the bench loop `concerto-rollout`'s, exactly as in the embedded `concerto train`.

mod auth;
mod checkpoint;
mod core;
pub mod experiment;
pub mod ingest_bench;
pub mod learner;
mod metrics;
mod wal;
pub mod worker;

// The embedded run's configuration resolution and run metrics, shared so that both runs resolve a
// config and score a run identically.
use crate::train::{config as run_config, metrics as run_metrics};
