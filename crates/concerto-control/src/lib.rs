//! Classical controllers and the time-interleaved mechanism of ConcertoRL (paper §3.2, Algorithm 1).
//!
//! Architecture invariant: no I/O, no clock, no randomness. Time is the step counter of the plant.

mod classical;
mod closed_loop;
mod episode;
mod error;
mod gains;
mod pid;
mod schedule;

pub use classical::{ClassicalRate, SimBench, classical_loop};
pub use closed_loop::{ClosedLoop, SafetySupervisor, StepOutcome};
pub use episode::{EpisodeStats, EpisodeSummary, TABLE3_WINDOW_START};
pub use error::ControlError;
pub use gains::{ControllerKind, PidGains};
pub use pid::Pid;
pub use schedule::{Schedule, SlotOwner};
