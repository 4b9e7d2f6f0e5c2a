//! # concerto-sac — the learning core of concerto
//!
//! Online soft actor-critic for the ConcertoRL scheme (paper §3.1–3.6, §4.1): the PID owns the
//! even 0.5 ms slots, the policy learnt here the odd ones. Pure computation on flat `f32`
//! vectors: no I/O, no clock (except [`bench`]), no async, no globals, no threads beyond burn's.
//!
//! * observations follow [`ObsLayout`] (§3.4, eqs. 95–97), actions are `act_dim` values in
//!   `[-1, 1]` (the caller scales them to torque);
//! * rewards are eq. 98's `−λ Σ|E_i|`, scaled by [`SacConfig::reward_scale`];
//! * [`SacConfig`] holds every hyper-parameter ([`SacConfig::paper`] = §4.1,
//!   [`SacConfig::default`] = what the prototype found to work);
//! * [`Sac`] trains with burn 0.22 (flex CPU backend): an update stacks the flat host
//!   parameters into tensors with a leading network axis and runs forward and written-out
//!   backward passes on them (`pass/`; burn's autodiff is the tests' reference, not the training
//!   path); the host-side Adam / Lion (`optim.rs`, same formulas as `burn::optim`) steps the
//!   flat vectors, which stay the source of truth and the checkpoint format;
//! * [`Sac::update_group`] updates several agents of one shape as one graph (each agent's
//!   weights, optimiser state, α, replay and random streams its own, the result bit-identical
//!   to its solo update): what `concerto train --seeds … --conditions …` runs;
//! * [`Policy`] (from `concerto-policy`, re-exported) runs the trained actor with plain `f32`
//!   loops for the 0.5 ms rollout slots (~2 µs at batch 1, versus several µs per burn op); the
//!   flat actor-weight order it reads is [`ActorSpec`]'s, defined there too.
//!
//! **Determinism.** Every random draw (weight init, minibatch indices, policy noise) comes from
//! a rand 0.9 `StdRng` derived from `(cfg.seed, stream, counter)` (`rng.rs`). burn's own RNG
//! (`Device::seed(u64)`, which on flex sets a process-global `SEED` mutex and would couple
//! agents and parallel tests) is never used: weights are initialised from host data. flex is
//! built without `rayon`, so its kernels are single-threaded and deterministic. One seed
//! therefore gives bit-identical runs in a process (`tests::same_seed_same_weights`), and a
//! checkpoint (`Sac::state_bytes`) resumes bit-exactly.
//!
//! **Allocator.** flex allocates a fresh buffer for every op; with glibc's default trimming a
//! large share of an update goes to page faults. A binary that runs the learner should keep
//! freed memory (e.g. `GLIBC_TUNABLES=glibc.malloc.trim_threshold=1073741824:glibc.malloc.mmap_threshold=33554432:glibc.malloc.top_pad=67108864`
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
pub use bench::{BenchResult, bench_updates};
pub use burn::tensor::Device;
pub use config::{OptimizerKind, SacConfig, preset};
// The actor's description, flat weight order and plain-f32 inference live in concerto-policy
// (no burn: what a bench host links); re-exported so that `concerto_sac::Policy` etc. still work.
pub use concerto_policy::{
    ActorKind, ActorSpec, ObsLayout, Policy, PolicyError, concerto_features,
};
pub use error::SacError;
pub use replay::{Batch, ReplayBuffer, ReplayExport, ReplayMark, ReplayRestore, Rows, RowsSince};

/// The CPU device this crate is tuned for (burn's `flex` backend).
pub fn cpu_device() -> Device {
    Device::flex()
}
