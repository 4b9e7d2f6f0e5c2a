//! The direct-drive tandem-wing test bench of ConcertoRL (paper §2, Appendices A–C), as settled by
//! `shared/plant-spec.md`.
//!
//! Four wings, each with a flapping angle φ (driven by a motor) and a passive pitch angle θ (held by a
//! membrane). The state of the whole bench is the 16-vector `[φ1..4, φ̇1..4, θ1..4, θ̇1..4]` in rad and
//! rad/s. Wings 1 and 2 are forewings, 3 and 4 hindwings; the tandem pairs are (1, 4) and (2, 3).
//!
//! Architecture invariant: this crate never does I/O, never reads the clock and has no global state.
//! Randomness (bench realism) comes only from seeds the caller passes in.

mod aero;
mod bench;
mod condition;
mod derived;
mod distribution;
mod dynamics;
mod error;
mod membrane;
mod params;
mod plant;
mod quadrature;
mod reference;
mod tandem;

pub use aero::{AddedMass, AeroTorques, single_wing_aero};
pub use bench::{BenchRealism, RealisticBench};
pub use condition::{Condition, NamedCondition};
pub use derived::Derived;
pub use distribution::{BenchDistribution, BenchPlan, MIN_REDRAW_STEPS, Range};
pub use dynamics::{Dynamics, WingLoads};
pub use error::PlantError;
pub use membrane::MembraneTerms;
pub use params::{PlantFile, PlantParams};
pub use plant::{Measurement, Plant, TandemWingPlant};
pub use reference::Reference;

/// The environment step of the bench: 2000 Hz (paper §4.1, "time step of 0.0005 seconds").
pub const DT: f64 = 0.0005;
/// Number of wings.
pub const WINGS: usize = 4;
/// Length of the state vector `[φ(4), φ̇(4), θ(4), θ̇(4)]`.
pub const STATE_DIM: usize = 16;
/// The damage limit of §3.5: any tracking error beyond 90° ends the episode.
pub const DAMAGE_LIMIT_RAD: f64 = std::f64::consts::FRAC_PI_2;
/// Degrees per radian helper.
pub const DEG: f64 = std::f64::consts::PI / 180.0;

/// Full plant state `[φ1..4, φ̇1..4, θ1..4, θ̇1..4]`.
pub type State = [f64; STATE_DIM];
/// One value per wing.
pub type PerWing = [f64; WINGS];
