//! Throughput benchmark the CLI calls.
//!
//! **Exception to the crate's no-I/O rule:** this module, and only its two benchmarks, read the
//! clock (`std::time::Instant`); [`bench_scaling`] also starts threads of its own. Everything
//! else in the crate is clock-free.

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

/// A fresh agent of seed `cfg.seed + k` on `threads` threads, its replay filled with enough
/// random transitions to update.
fn filled_agent(
    cfg: &SacConfig,
    layout: ObsLayout,
    k: usize,
    threads: usize,
    rng: &mut StdRng,
) -> Result<Sac, SacError> {
    let (od, act_dim) = (layout.obs_dim(), layout.wings);
    let c = SacConfig {
        seed: cfg.seed + k as u64,
        replay_capacity: cfg.replay_capacity.min(100_000).max(cfg.batch_size),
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
    Ok(sac)
}

/// What [`bench_scaling`] measured, updates/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScalingResult {
    pub threads: usize,
    /// One experiment on one thread.
    pub one: f64,
    /// One experiment on `threads` threads (`[learner] threads`).
    pub many: f64,
    /// `threads` experiments of one thread each, updating at once on their own OS threads,
    /// summed: work that shares nothing (no join, no weight read by two threads), the reference
    /// a split of one update over the same cores is measured against.
    pub apart: f64,
    /// Blocks of each kind timed.
    pub blocks: usize,
}

/// Updates per block of [`bench_scaling`].
const BLOCK: usize = 25;

/// [`ScalingResult`] for `threads ≥ 2`: the three kinds take turns in blocks of [`BLOCK`]
/// updates for about `seconds` in all, so that a slow spell of a shared machine (seconds long)
/// falls on all three alike instead of on whichever ran then; each is its blocks' updates over
/// their summed time.
pub fn bench_scaling(
    cfg: &SacConfig,
    layout: ObsLayout,
    seconds: f64,
    threads: usize,
) -> Result<ScalingResult, SacError> {
    if threads < 2 {
        return Err(SacError::Config("scaling needs threads >= 2".into()));
    }
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let mut one = filled_agent(cfg, layout, 0, 1, &mut rng)?;
    let mut many = filled_agent(cfg, layout, 0, threads, &mut rng)?;
    let mut apart = (0..threads)
        .map(|k| filled_agent(cfg, layout, k, 1, &mut rng))
        .collect::<Result<Vec<_>, _>>()?;
    let run = |sac: &mut Sac| -> Result<(), SacError> {
        for _ in 0..BLOCK {
            sac.update()?;
        }
        Ok(())
    };
    let apart_block = |agents: &mut [Sac]| -> Result<(), SacError> {
        std::thread::scope(|s| {
            let handles: Vec<_> = agents.iter_mut().map(|a| s.spawn(|| run(a))).collect();
            handles.into_iter().try_for_each(|h| {
                h.join()
                    .map_err(|_| SacError::Internal("a bench thread panicked".into()))?
            })
        })
    };
    // Warm-up (allocator, optimiser state, the pool's threads).
    run(&mut one)?;
    run(&mut many)?;
    apart_block(&mut apart)?;
    let (mut t_one, mut t_many, mut t_apart) = (0.0, 0.0, 0.0);
    let start = Instant::now();
    let mut blocks = 0;
    while blocks < 3 || start.elapsed().as_secs_f64() < seconds {
        let t = Instant::now();
        run(&mut one)?;
        t_one += t.elapsed().as_secs_f64();
        let t = Instant::now();
        run(&mut many)?;
        t_many += t.elapsed().as_secs_f64();
        let t = Instant::now();
        apart_block(&mut apart)?;
        t_apart += t.elapsed().as_secs_f64();
        blocks += 1;
    }
    let updates = (blocks * BLOCK) as f64;
    Ok(ScalingResult {
        threads,
        one: updates / t_one,
        many: updates / t_many,
        apart: threads as f64 * updates / t_apart,
        blocks,
    })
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
    let od = layout.obs_dim();
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let mut agents = Vec::with_capacity(experiments);
    for k in 0..experiments {
        agents.push(filled_agent(cfg, layout, k, threads, &mut rng)?);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_times_every_kind_in_turns_and_needs_two_threads() {
        let cfg = SacConfig {
            batch_size: 16,
            learning_starts: 16,
            critic_hidden: vec![8, 8],
            concerto_hidden: 8,
            ..SacConfig::default()
        };
        let layout = ObsLayout::new(2, 2);
        assert!(matches!(
            bench_scaling(&cfg, layout, 0.0, 1),
            Err(SacError::Config(_))
        ));
        let r = bench_scaling(&cfg, layout, 0.0, 2).unwrap();
        assert_eq!(
            (r.threads, r.blocks),
            (2, 3),
            "at least three blocks of each"
        );
        for v in [r.one, r.many, r.apart] {
            assert!(v.is_finite() && v > 0.0, "{r:?}");
        }
    }
}
