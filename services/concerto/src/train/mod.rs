//! `concerto train`: the embedded run — the experiment's `Session` and its benches in one process,
//! wired by plain calls in a fixed order so that one seed gives one run, bit for bit.

mod experiment;
pub mod metrics_csv;
mod run;

pub use run::{TrainArgs, run};
