//! Classical controllers and the time-interleaved mechanism of ConcertoRL (paper §3.2, Algorithm 1).
//!
//! Architecture invariant: no I/O, no clock, no randomness. Time is the step counter of the plant.

mod closed_loop;
mod error;
mod gains;
mod pid;
mod schedule;

pub use closed_loop::{ClosedLoop, StepOutcome, SafetySupervisor};
pub use error::ControlError;
pub use gains::{ControllerKind, PidGains};
pub use pid::Pid;
pub use schedule::{Schedule, SlotOwner};
