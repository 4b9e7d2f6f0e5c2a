//! Deterministic random streams. Every random draw of the crate comes from a `StdRng` derived
//! from `(seed, stream, counter)` by a SplitMix64 hash, so results never depend on global state
//! (burn's `Device::seed` is process-global and unused here) and a checkpoint only needs the
//! counters to resume bit-exactly.

use rand::SeedableRng;
use rand::rngs::StdRng;

/// Weight initialisation of the actor.
pub(crate) const STREAM_ACTOR_INIT: u64 = 1;
/// Weight initialisation of the critics.
pub(crate) const STREAM_CRITIC_INIT: u64 = 2;
/// Minibatch indices and policy noise of update number `counter`.
pub(crate) const STREAM_UPDATE: u64 = 3;
/// Exploration noise of `Sac::act` call number `counter`.
pub(crate) const STREAM_ACT: u64 = 4;

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The RNG of draw `counter` of `stream` under `seed`.
pub(crate) fn stream_rng(seed: u64, stream: u64, counter: u64) -> StdRng {
    let s = splitmix64(splitmix64(splitmix64(seed) ^ stream) ^ counter);
    StdRng::seed_from_u64(s)
}
