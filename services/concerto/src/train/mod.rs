//! `concerto train`: the embedded run — learner and rollout workers in one process, wired by plain
//! calls in a fixed order so that one seed gives one run, bit for bit.

pub(crate) mod config;
pub(crate) mod metrics;
mod run;

pub use run::{TrainArgs, run};
