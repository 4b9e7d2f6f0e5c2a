//! # concerto-policy — what a bench host needs to act and to report
//!
//! The part of concerto that a bench host links besides the network client: no burn, no sled, no
//! async, no plant. Training (burn, `concerto-sac`) and storage (sled, `concerto-store`) stay
//! on the learner's side.
//!
//! * [`ObsLayout`]: the flat order of the observation of §3.4 (eqs. 95–97);
//! * [`ActorSpec`] / [`ActorKind`]: the actor architecture and the **flat actor-weight order**
//!   (an API boundary: what `Sac::actor_weights` returns, `policy export` writes and
//!   [`Policy::from_weights`] reads), with [`concerto_features`], the §3.6 feature map;
//! * [`Policy`]: the inference-only actor on plain `f32` loops for the 0.5 ms slots;
//! * [`Transition`]: (s, a, r, s', done) of eq. 98's reward and the version that acted;
//! * [`RunMetrics`] / [`BenchProgress`]: the run's eq. 99 running average and error figures;
//! * [`Batcher`] / [`Batch`]: transitions cut into upload batches of one policy version each;
//! * [`FlatBatch`]: the wire's flat arrays and [`FlatBatch::validate`], the check of peer input.
//!
//! Errors are [`PolicyError`]; nothing here panics on caller- or peer-provided data.

mod batcher;
mod error;
mod flat_batch;
mod layout;
mod metrics;
mod policy;
mod spec;
mod transition;

pub use batcher::{Batch, Batcher};
pub use error::{PolicyError, check_slice};
pub use flat_batch::FlatBatch;
pub use layout::ObsLayout;
pub use metrics::{AVG_WINDOW, BenchProgress, DAMAGE_LIMIT_RAD, DEG, EDGE_STEPS, RunMetrics};
pub use policy::Policy;
pub use spec::{ActorKind, ActorSpec, concerto_features, feature_matrix};
pub use transition::Transition;
