//! # concerto-sac — the learning core of concerto
//!
//! Online soft actor-critic for the ConcertoRL scheme (paper §3.1–3.6, §4.1): the PID owns the
//! even 0.5 ms slots, the policy learnt here the odd ones. Pure computation on flat `f32`
//! vectors: no I/O, no clock (except [`bench`]), no async, no globals, no threads but an update's
//! two halves and row shares on rayon's pool ([`Sac::set_threads`]).
//!
//! * observations follow [`ObsLayout`] (§3.4, eqs. 95–97), actions are `act_dim` values in
//!   `[-1, 1]` (the caller scales them to torque);
//! * rewards are eq. 98's `−λ Σ|E_i|`, scaled by [`SacConfig::reward_scale`];
//! * [`SacConfig`] holds every hyper-parameter ([`SacConfig::paper`] = §4.1,
//!   [`SacConfig::default`] = what the prototype found to work);
//! * [`Sac`] trains on the host: an update stacks the flat parameters into arrays with a leading
//!   network axis and runs forward and written-out backward passes on them (`pass/`: the matmuls
//!   are direct `gemm` calls, the kernels burn's flex backend runs, with the bias add, ReLU and
//!   masks fused into one loop over each product; the head's and the gate's `exp`, `ln` and
//!   `tanh` eight lanes at a time, `pass/vmath.rs`); burn's autodiff on the same networks is the
//!   tests' reference, not a dependency of the training path. The host-side Adam / Lion
//!   (`optim.rs`, same formulas as `burn::optim`, also a test reference) steps the flat vectors,
//!   which stay the source of truth and the checkpoint format;
//! * [`Sac::update_group`] updates several agents of one shape as one graph (each agent's
//!   weights, optimiser state, α, replay and random streams its own, the result bit-identical
//!   to its solo update): what `concerto train --seeds … --conditions …` runs;
//! * [`Policy`] (from `concerto-policy`, re-exported) runs the trained actor with plain `f32`
//!   loops for the 0.5 ms rollout slots (~2 µs at batch 1); the
//!   flat actor-weight order it reads is [`ActorSpec`]'s, defined there too.
//!
//! **Determinism.** Every random draw (weight init, minibatch indices, policy noise) comes from
//! a rand 0.9 `StdRng` derived from `(cfg.seed, stream, counter)` (`rng.rs`). Every `gemm` call
//! runs on the calling thread (`Parallelism::None`), an update's row shares add their sums in
//! share order, and a value either half of an update may compute is the same whoever computes
//! it (`OnceLock` cells, `update.rs`), so one seed and one thread count give bit-identical runs
//! of one build
//! (`tests::same_seed_same_weights`), and a checkpoint (`Sac::state_bytes`) resumes bit-exactly.
//!
//! **Allocator.** An update allocates its activations afresh; with glibc's default trimming a
//! share of that goes to page faults. A binary that runs the learner should keep freed memory
//! (e.g. `GLIBC_TUNABLES=glibc.malloc.trim_threshold=1073741824:glibc.malloc.mmap_threshold=33554432:glibc.malloc.top_pad=67108864`
//! or a `#[global_allocator]` such as mimalloc); this library sets no global state itself.

#[cfg(test)]
mod actor;
mod agent;
pub mod bench;
mod config;
mod critic;
mod error;
#[cfg(test)]
mod flat;
mod optim;
mod pass;
mod replay;
mod rng;
mod update;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_group;

pub use agent::{Sac, UpdateStats};
pub use bench::{BenchResult, ScalingResult, bench_scaling, bench_updates};
pub use config::{OptimizerKind, SacConfig, preset};
// The actor's description, flat weight order and plain-f32 inference live in concerto-policy
// (no burn: what a bench host links); re-exported so that `concerto_sac::Policy` etc. still work.
pub use concerto_policy::{
    ActorKind, ActorSpec, ObsLayout, Policy, PolicyError, concerto_features,
};
pub use error::SacError;
pub use replay::{Batch, ReplayBuffer, ReplayExport, ReplayMark, ReplayRestore, Rows, RowsSince};
