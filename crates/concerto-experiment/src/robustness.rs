//! A policy scored on benches it may meet (docs/robustness.md): `benches` draws of a
//! [`BenchDistribution`] under an evaluation seed, each flown by the deterministic policy, the
//! 1000 Hz PID and the 2000 Hz PID alone, scored as Table 3 scores a run (from rest, the mean cost
//! over steps 1000..`steps`). Benches are independent, so they are split over cores (rayon); the
//! result is in bench order and the same on any number of cores.

use std::collections::BTreeMap;

use concerto_control::{ClassicalRate, ControlError, ControllerKind, EpisodeSummary};
use concerto_plant::{BenchDistribution, BenchRealism};
use concerto_policy::Policy;
use concerto_rollout::{RolloutError, evaluate};
use rayon::prelude::*;
use serde::Serialize;

use crate::{ResolvedRun, classical_episode, improvement_pct};

/// One bench's three scores.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BenchScore {
    /// The bench's identity in the distribution (0..benches).
    pub index: u64,
    pub realism: BenchRealism,
    /// The factor each perturbed plant parameter of this bench is scaled by (the draw behind
    /// `realism.perturb`'s σ), so a report can say which bench is hard and why.
    pub factors: BTreeMap<String, f64>,
    pub policy: EpisodeSummary,
    pub pid_1000hz: EpisodeSummary,
    pub pid_2000hz: EpisodeSummary,
    /// The 1000 Hz PID alone with the run's partner's derivative filter, when the run has one
    /// (`[rollout] classical_derivative_filter`): what the filter alone does for the PID. The
    /// improvement stays measured against the paper's `pid_1000hz`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pid_1000hz_filtered: Option<EpisodeSummary>,
}

impl BenchScore {
    /// 1 − policy / PID 1000 Hz, in percent (how Table 3's improvement is stated); none if either
    /// has no score — in particular when the PID alone passed 90° on this bench (see
    /// [`BenchScore::pid_1000hz_damaged`]).
    pub fn improvement_pct(&self) -> Option<f64> {
        cost_improvement_pct(&self.policy, &self.pid_1000hz)
    }

    /// The same improvement on the wings' true angles (`EpisodeSummary::avg_true_cost`): what the
    /// policy does to the tracking error itself, without the sensor noise both costs carry on a
    /// noisy bench (equal to [`BenchScore::improvement_pct`] on a bench without noise).
    pub fn true_improvement_pct(&self) -> Option<f64> {
        match (self.policy.avg_true_cost, self.pid_1000hz.avg_true_cost) {
            (Some(p), Some(b)) if !self.pid_1000hz.terminated => improvement_pct(p, b),
            _ => None,
        }
    }

    /// 1 − policy / PID 2000 Hz, in percent (Table 3's second comparison).
    pub fn improvement_vs_2000hz_pct(&self) -> Option<f64> {
        cost_improvement_pct(&self.policy, &self.pid_2000hz)
    }

    /// The 1000 Hz PID alone damaged this bench (passed 90° before the scoring window ended), so
    /// there is no improvement to state: the policy flew a bench its baseline breaks.
    pub fn pid_1000hz_damaged(&self) -> bool {
        self.pid_1000hz.terminated
    }
}

fn cost_improvement_pct(policy: &EpisodeSummary, baseline: &EpisodeSummary) -> Option<f64> {
    improvement_pct(policy.avg_reward?, baseline.avg_reward?)
}

#[derive(Debug, thiserror::Error)]
pub enum RobustnessError {
    #[error(transparent)]
    Rollout(#[from] RolloutError),
    #[error(transparent)]
    Control(#[from] ControlError),
}

/// Scores `policy` on benches `0..benches` of `dist` under `seed` (the run's condition, plant
/// parameters and rollout settings; the distribution replaces the run's own realism).
pub fn score_on_benches(
    policy: &Policy,
    run: &ResolvedRun,
    dist: &BenchDistribution,
    seed: u64,
    benches: u64,
    steps: u64,
) -> Result<Vec<BenchScore>, RobustnessError> {
    (0..benches)
        .into_par_iter()
        .map(|index| {
            let realism = dist.draw(seed, index);
            let classical = |rate, filter| {
                classical_episode(
                    &run.condition,
                    &run.params,
                    &realism,
                    ControllerKind::Pid,
                    rate,
                    filter,
                    steps,
                )
            };
            let filter = run.config.rollout.classical_derivative_filter;
            Ok(BenchScore {
                index,
                policy: evaluate(
                    policy,
                    &run.config.rollout,
                    &run.condition,
                    &run.params,
                    &realism,
                    steps,
                )?,
                pid_1000hz: classical(ClassicalRate::Hz1000, None)?,
                pid_2000hz: classical(ClassicalRate::Hz2000, None)?,
                pid_1000hz_filtered: match filter {
                    Some(_) => Some(classical(ClassicalRate::Hz1000, filter)?),
                    None => None,
                },
                factors: realism.perturbation_factors(),
                realism,
            })
        })
        .collect()
}
