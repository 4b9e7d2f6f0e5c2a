//! Throughput benchmark the CLI calls.
//!
//! **Exception to the crate's no-I/O rule:** this module, and only this function, reads the
//! clock (`std::time::Instant`). Everything else in the crate is clock-free.

use std::time::Instant;

use rand::Rng;
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::{ObsLayout, Policy, Sac, SacConfig, SacError};

/// What [`bench_updates`] measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BenchResult {
    /// Experiments updated together as one group ([`Sac::update_group`]).
    pub experiments: usize,
    /// SAC gradient updates per second of one experiment (batch `cfg.batch_size`).
    pub updates_per_second: f64,
    /// Updates per second summed over the experiments of the group.
    pub total_updates_per_second: f64,
    /// Mean time of one deterministic [`Policy::act`] (batch 1), µs.
    pub inference_us: f64,
    /// Mean time of one stochastic [`Policy::act`] (batch 1), µs.
    pub inference_stochastic_us: f64,
    /// Updates timed.
    pub updates: u64,
}

/// Fills `experiments` fresh agents (seeds `cfg.seed + k`) with random transitions, times
/// their group update ([`Sac::update_group`]; a solo `update()` when `experiments == 1`) for
/// about `seconds`, then times the plain-f32 [`Policy`] at batch 1.
pub fn bench_updates(
    cfg: &SacConfig,
    layout: ObsLayout,
    seconds: f64,
    experiments: usize,
    threads: usize,
) -> Result<BenchResult, SacError> {
    if experiments == 0 {
        return Err(SacError::Config("experiments must be >= 1".into()));
    }
    let act_dim = layout.wings;
    let mut cfg = cfg.clone();
    cfg.replay_capacity = cfg.replay_capacity.min(100_000).max(cfg.batch_size);
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let od = layout.obs_dim();
    let mut agents = Vec::with_capacity(experiments);
    for k in 0..experiments {
        let c = SacConfig {
            seed: cfg.seed + k as u64,
            ..cfg.clone()
        };
        let mut sac = Sac::new(&c, layout, act_dim)?;
        sac.set_threads(threads);
        let n = sac.min_transitions().max(2 * cfg.batch_size);
        for _ in 0..n {
            let o: Vec<f32> = (0..od).map(|_| rng.random_range(-1.0..1.0)).collect();
            let a: Vec<f32> = (0..act_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let o2: Vec<f32> = (0..od).map(|_| rng.random_range(-1.0..1.0)).collect();
            sac.push(&o, &a, -rng.random::<f32>(), &o2, false)?;
        }
        agents.push(sac);
    }
    let mut step = || -> Result<(), SacError> {
        let mut group: Vec<&mut Sac> = agents.iter_mut().collect();
        for r in Sac::update_group(&mut group)? {
            r?;
        }
        Ok(())
    };
    // Warm-up (allocator, optimiser state creation).
    for _ in 0..20 {
        step()?;
    }
    let start = Instant::now();
    let mut updates = 0u64;
    while updates < 10 || start.elapsed().as_secs_f64() < seconds {
        step()?;
        updates += 1;
    }
    let updates_per_second = updates as f64 / start.elapsed().as_secs_f64();
    let sac = &agents[0];

    let policy = Policy::from_weights(sac.actor_spec(), &sac.actor_weights())?;
    let obs: Vec<f32> = (0..od).map(|_| rng.random_range(-1.0..1.0)).collect();
    let reps = 20_000u32;
    let mut sink = 0.0f32;
    let t = Instant::now();
    for _ in 0..reps {
        sink += policy.act(std::hint::black_box(&obs), None::<&mut StdRng>)[0];
    }
    let inference_us = t.elapsed().as_secs_f64() * 1e6 / reps as f64;
    let t = Instant::now();
    for _ in 0..reps {
        sink += policy.act(std::hint::black_box(&obs), Some(&mut rng))[0];
    }
    let inference_stochastic_us = t.elapsed().as_secs_f64() * 1e6 / reps as f64;
    std::hint::black_box(sink);
    Ok(BenchResult {
        experiments,
        updates_per_second,
        total_updates_per_second: updates_per_second * experiments as f64,
        inference_us,
        inference_stochastic_us,
        updates,
    })
}
