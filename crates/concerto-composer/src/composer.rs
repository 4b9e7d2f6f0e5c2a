//! Algorithm 2 ("Rule-Based Policy Composer", ConcertoRL §3.3) over flat actor weight vectors.
//!
//! Rewards are tracking COSTS (eq 98: a weighted sum of |tracking error|): lower is better, so
//! `V_curr < V_hist` is an improvement. See docs/composer.md for the pseudocode and every reading.

use serde::{Deserialize, Serialize};

use crate::fit::{LineFit, mean, polyfit};
use crate::{Branch, ComposerConfig, ComposerError, ComposerMode};

/// Everything Algorithm 2 carries from one call to the next (its "Input"/"return" lists, without
/// `R_deque`, and without `C_unb`, which the printed algorithm never uses).
///
/// `None` stands for "not set yet": `v_hist = None` behaves as `V_hist = +∞` (so the first call is
/// always a new best, line 3), and `vs_last`/`vi_last = None` behave as `+∞` (this is never observed:
/// lines 17–29 are only reached after a call that ran lines 33–34). `None` rather than `f64::INFINITY`
/// keeps the state representable in JSON.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComposerState {
    /// `V_hist`: best (lowest) window mean so far; set only by line 7.
    pub v_hist: Option<f64>,
    /// `V_last`: the previous call's window mean (lines 8, 15, 35).
    pub v_last: Option<f64>,
    /// `VS_last`: the slope of the last fit recorded by line 34.
    pub vs_last: Option<f64>,
    /// `VI_last`: the intercept of the last fit recorded by line 33.
    pub vi_last: Option<f64>,
    /// `π` after line 32: the policy currently published (always equal to `pi_targ`).
    pub pi: Option<Vec<f32>>,
    /// `π_targ`: the composed policy (lines 4, 12, 19, 21, 25, 27).
    pub pi_targ: Option<Vec<f32>>,
    /// `π_hist`: the policy of the best window (line 5).
    pub pi_hist: Option<Vec<f32>>,
    /// `π_lastup`: the last "update point", the policy reverts go back to (lines 6, 14).
    pub pi_lastup: Option<Vec<f32>>,
    /// `π_last`: SAC's raw policy as given to the previous call that ran line 31.
    pub pi_last: Option<Vec<f32>>,
    /// Guarded mode: consecutive guard reverts (reset by a window of SAC's actor that passes).
    #[serde(default)]
    pub guard_failures: u32,
    /// Guarded mode: back-off windows still to hold `π_hist`.
    #[serde(default)]
    pub guard_hold: u32,
    /// Guarded mode: the last decision published `π_hist` by the guard, so the window now
    /// measured is `π_hist`'s, not SAC's.
    #[serde(default)]
    pub guarding: bool,
    /// The policy published for the window now running (the last decision's, or what the
    /// learner published before the first decision, [`Composer::note_published`]).
    #[serde(default)]
    pub acting: Option<Vec<f32>>,
}

impl ComposerState {
    /// Checks that a (restored) state is one Algorithm 2 can reach: once `V_hist` is set, so are
    /// `V_last`, `π`, `π_targ`, `π_hist`, `π_lastup`; `VS_last`, `VI_last` and `π_last` are set together.
    pub fn check(&self) -> Result<(), ComposerError> {
        let bad = |m: &str| Err(ComposerError::InvalidState(m.to_owned()));
        let hist_set = self.v_hist.is_some();
        let after_best = [
            self.v_last.is_some(),
            self.pi.is_some(),
            self.pi_targ.is_some(),
            self.pi_hist.is_some(),
            self.pi_lastup.is_some(),
        ];
        if after_best.iter().any(|&set| set != hist_set) {
            return bad("V_hist, V_last, pi, pi_targ, pi_hist and pi_lastup must be set together");
        }
        let trend = [
            self.vs_last.is_some(),
            self.vi_last.is_some(),
            self.pi_last.is_some(),
        ];
        if trend.iter().any(|&set| set != trend[0]) || (trend[0] && !hist_set) {
            return bad("VS_last, VI_last and pi_last must be set together, and only after V_hist");
        }
        let finite = [self.v_hist, self.v_last, self.vs_last, self.vi_last]
            .into_iter()
            .flatten()
            .all(f64::is_finite);
        if !finite {
            return bad("V_hist, V_last, VS_last and VI_last must be finite");
        }
        let weights = [
            &self.pi,
            &self.pi_targ,
            &self.pi_hist,
            &self.pi_lastup,
            &self.pi_last,
            &self.acting,
        ];
        if !weights
            .into_iter()
            .flatten()
            .flatten()
            .all(|w| w.is_finite())
        {
            return bad("stored policies must be finite");
        }
        Ok(())
    }
}

/// Result of one composition step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    /// The branch of Algorithm 2 that fired.
    pub branch: Branch,
    /// `π_targ` after the step: the weights to publish (and to load back into the actor, line 32).
    pub weights: Vec<f32>,
    /// `V_curr`, line 1.
    pub v_curr: f64,
    /// `VS_curr`, line 2.
    pub slope: f64,
    /// `VI_curr`, line 2.
    pub intercept: f64,
    /// `C_sca` of line 10 when it was computed (every branch but [`Branch::NewBest`]); it only
    /// affects the weights in [`Branch::Blend`].
    pub c_sca: Option<f64>,
}

/// The policy composer: configuration plus the state of Algorithm 2. Serialisable as a whole so a
/// learner can checkpoint and restore it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Composer {
    config: ComposerConfig,
    state: ComposerState,
}

/// What a step will do, computed without touching the state.
struct Plan {
    branch: Branch,
    weights: Vec<f32>,
    /// Line 14: `π_lastup ← π`.
    set_lastup: bool,
    c_sca: Option<f64>,
}

fn inconsistent(what: &str) -> ComposerError {
    ComposerError::InvalidState(format!("{what} is missing although V_hist is set"))
}

fn stored<'a>(v: &'a Option<Vec<f32>>, what: &str) -> Result<&'a [f32], ComposerError> {
    v.as_deref().ok_or_else(|| inconsistent(what))
}

/// `a < b` with `None` standing for `+∞`.
fn below(a: f64, b: Option<f64>) -> bool {
    b.is_none_or(|b| a < b)
}

/// Algorithm 2 line 25: `π·1 + π_last·(C_sca − 1) + π_lastup·(1 − C_sca)`, computed per weight in f64
/// and rounded once to f32.
pub fn blend(pi: &[f32], pi_last: &[f32], pi_lastup: &[f32], c_sca: f64) -> Vec<f32> {
    pi.iter()
        .zip(pi_last)
        .zip(pi_lastup)
        .map(|((&p, &l), &u)| {
            (f64::from(p) * 1.0 + f64::from(l) * (c_sca - 1.0) + f64::from(u) * (1.0 - c_sca))
                as f32
        })
        .collect()
}

impl Composer {
    /// A composer that has seen nothing yet (`V_hist = +∞`): its first successful call is a
    /// [`Branch::NewBest`]. The config is checked on every [`Composer::compose`].
    pub fn new(config: ComposerConfig) -> Self {
        Self {
            config,
            state: ComposerState::default(),
        }
    }

    /// Rebuilds a composer from a checkpointed config and state.
    pub fn from_parts(config: ComposerConfig, state: ComposerState) -> Self {
        Self { config, state }
    }

    /// The configuration.
    pub fn config(&self) -> &ComposerConfig {
        &self.config
    }

    /// The state of Algorithm 2 (for checkpoints and diagnostics).
    pub fn state(&self) -> &ComposerState {
        &self.state
    }

    /// Splits into config and state.
    pub fn into_parts(self) -> (ComposerConfig, ComposerState) {
        (self.config, self.state)
    }

    /// The policy currently published (`π` after line 32), if any call succeeded yet.
    pub fn current(&self) -> Option<&[f32]> {
        self.state.pi.as_deref()
    }

    /// `π_hist`, the policy of the best window so far.
    pub fn best(&self) -> Option<&[f32]> {
        self.state.pi_hist.as_deref()
    }

    /// Guarded mode: the guard published `π_hist` for the window now starting.
    pub fn guarding(&self) -> bool {
        self.state.guarding
    }

    /// Records weights published outside a decision (the learner's initial policy), so that the
    /// first window is credited to the policy that acted in it. Non-finite weights are ignored.
    pub fn note_published(&mut self, weights: &[f32]) {
        if weights.iter().all(|w| w.is_finite()) {
            self.state.acting = Some(weights.to_vec());
        }
    }

    /// Guarded mode: whoever publishes must publish only this composer's decisions, so that each
    /// window measures exactly one policy, the one the next decision credits (docs/composer.md).
    pub fn publishes_only_decisions(&self) -> bool {
        self.config.mode == ComposerMode::Guarded
    }

    /// One run of Algorithm 2. `rewards` is `R_deque`, the window of per-step costs (lower is
    /// better); `pi` is the actor's weights as SAC produced them now. Returns the branch and
    /// `π_targ`, the weights to publish.
    ///
    /// On `Err` (empty window or weights, non-finite reward/weight/statistic, length mismatch,
    /// non-finite blend, invalid config or state) nothing changes: the composer keeps its state and
    /// its last published policy.
    pub fn compose(&mut self, rewards: &[f64], pi: &[f32]) -> Result<Decision, ComposerError> {
        self.config.validate()?;
        self.state.check()?;
        if rewards.is_empty() {
            return Err(ComposerError::EmptyWindow);
        }
        if pi.is_empty() {
            return Err(ComposerError::EmptyWeights);
        }
        if let Some((index, &value)) = rewards.iter().enumerate().find(|(_, r)| !r.is_finite()) {
            return Err(ComposerError::NonFiniteReward { index, value });
        }
        if let Some((index, &value)) = pi.iter().enumerate().find(|(_, w)| !w.is_finite()) {
            return Err(ComposerError::NonFiniteWeight { index, value });
        }
        self.check_lengths(pi.len())?;

        // Line 1 (eq 99) and line 2.
        let v_curr = mean(rewards);
        let fit = polyfit(rewards);
        if !(v_curr.is_finite() && fit.slope.is_finite() && fit.intercept.is_finite()) {
            return Err(ComposerError::NonFiniteStatistics {
                v_curr,
                slope: fit.slope,
                intercept: fit.intercept,
            });
        }

        let plan = self.plan(v_curr, fit, pi)?;
        Ok(self.apply(plan, v_curr, fit, pi))
    }

    /// Every stored policy must have the length of `pi`.
    fn check_lengths(&self, got: usize) -> Result<(), ComposerError> {
        let s = &self.state;
        for v in [
            &s.pi,
            &s.pi_targ,
            &s.pi_hist,
            &s.pi_lastup,
            &s.pi_last,
            &s.acting,
        ]
        .into_iter()
        .flatten()
        {
            if v.len() != got {
                return Err(ComposerError::WeightLenMismatch {
                    expected: v.len(),
                    got,
                });
            }
        }
        Ok(())
    }

    /// Lines 3–30 (and the guard of [`ComposerMode::Guarded`]), without side effects.
    fn plan(&self, v_curr: f64, fit: LineFit, pi: &[f32]) -> Result<Plan, ComposerError> {
        let s = &self.state;
        let cfg = &self.config;
        let accept = |branch, set_lastup, c_sca| Plan {
            branch,
            weights: pi.to_vec(),
            set_lastup,
            c_sca,
        };
        // Not in the paper: a back-off window of Guarded mode; Algorithm 2 does not run.
        if cfg.mode == ComposerMode::Guarded && s.guard_hold > 0 {
            return Ok(Plan {
                branch: Branch::GuardHold,
                weights: stored(&s.pi_hist, "pi_hist")?.to_vec(),
                set_lastup: false,
                c_sca: None,
            });
        }
        // Line 3: `V_curr < V_hist`, with an unset V_hist as +∞.
        let v_hist = match s.v_hist {
            Some(h) if v_curr >= h => h,
            _ => return Ok(accept(Branch::NewBest, true, None)),
        };
        // Line 9 else.
        let v_last = s.v_last.ok_or_else(|| inconsistent("V_last"))?;
        // Line 10.
        let c_sca = cfg.c_ref * (v_curr / v_last);
        let keep = |branch, v: &Option<Vec<f32>>, what| -> Result<Plan, ComposerError> {
            Ok(Plan {
                branch,
                weights: stored(v, what)?.to_vec(),
                set_lastup: false,
                c_sca: Some(c_sca),
            })
        };
        // Not in the paper: the drawdown guard of Guarded mode, between lines 10 and 11.
        if cfg.mode == ComposerMode::Guarded && v_curr > v_hist * (1.0 + cfg.max_drawdown) {
            return keep(Branch::GuardRevert, &s.pi_hist, "pi_hist");
        }
        // Line 11. Its `end` is missing in print; it closes after line 30 (docs/composer.md, A1).
        if v_curr >= v_last {
            // No rule fires: π_targ keeps its value and line 32 republishes it.
            return keep(Branch::Hold, &s.pi_targ, "pi_targ");
        }
        // Line 12 (π_targ ← π) is what lines 13–15 and 19 publish.
        // Line 13.
        if v_curr < v_hist * cfg.near_best_factor {
            // Lines 14–15.
            return Ok(accept(Branch::ImprovingNearBest, true, Some(c_sca)));
        }
        // Lines 17–29.
        let slope_fell = below(fit.slope, s.vs_last); // line 17
        let intercept_fell = below(fit.intercept, s.vi_last); // lines 18, 24
        match (slope_fell, intercept_fell) {
            (true, true) => Ok(accept(Branch::TrendAccept, false, Some(c_sca))), // line 19
            (true, false) => keep(Branch::TrendRevert, &s.pi_lastup, "pi_lastup"), // line 21
            (false, true) => {
                // Line 25.
                let pi_last = stored(&s.pi_last, "pi_last")?;
                let pi_lastup = stored(&s.pi_lastup, "pi_lastup")?;
                let weights = blend(pi, pi_last, pi_lastup, c_sca);
                if let Some(index) = weights.iter().position(|w| !w.is_finite()) {
                    return Err(ComposerError::NonFiniteBlend { index, c_sca });
                }
                Ok(Plan {
                    branch: Branch::Blend,
                    weights,
                    set_lastup: false,
                    c_sca: Some(c_sca),
                })
            }
            (false, false) => keep(Branch::RevertToLastUpdate, &s.pi_lastup, "pi_lastup"), // line 27
        }
    }

    /// Applies a plan: the assignments of lines 4–8, 14–15 and 31–35 (and the guard's back-off).
    /// Cannot fail.
    fn apply(&mut self, plan: Plan, v_curr: f64, fit: LineFit, pi: &[f32]) -> Decision {
        let max_hold = self.config.max_guard_hold;
        let guarded = self.config.mode == ComposerMode::Guarded;
        let s = &mut self.state;
        match plan.branch {
            Branch::GuardHold => {
                s.guard_hold -= 1;
                s.guarding = true;
                s.pi_targ = Some(plan.weights.clone());
                s.pi = Some(plan.weights.clone());
                s.acting = Some(plan.weights.clone());
                return Decision {
                    branch: plan.branch,
                    weights: plan.weights,
                    v_curr,
                    slope: fit.slope,
                    intercept: fit.intercept,
                    c_sca: None,
                };
            }
            Branch::GuardRevert => {
                s.guard_failures = s.guard_failures.saturating_add(1);
                let backoff = 1u64 << (s.guard_failures - 1).min(32);
                s.guard_hold = (backoff - 1).min(u64::from(max_hold)) as u32;
                s.guarding = true;
            }
            _ => {
                // A window of SAC's own actor within the guard ends the back-off.
                if !s.guarding {
                    s.guard_failures = 0;
                }
                s.guarding = false;
            }
        }
        if plan.branch == Branch::NewBest {
            // Lines 4–8. Lines 31–35 belong to the `else` of line 9 and do not run.
            // Guarded mode credits the window to the policy that acted in it (the last published
            // one), not to SAC's weights at its end, so a revert restores a policy whose cost was
            // measured (docs/composer.md).
            let acted = match (&s.acting, guarded) {
                (Some(p), true) => p.clone(),
                _ => pi.to_vec(),
            };
            s.pi_targ = Some(pi.to_vec());
            s.pi_hist = Some(acted);
            s.pi_lastup = Some(pi.to_vec());
            s.v_hist = Some(v_curr);
            s.v_last = Some(v_curr);
        } else {
            if plan.set_lastup {
                s.pi_lastup = Some(pi.to_vec()); // line 14 (line 15 is subsumed by line 35)
            }
            s.pi_targ = Some(plan.weights.clone());
            s.pi_last = Some(pi.to_vec()); // line 31
            s.vi_last = Some(fit.intercept); // line 33
            s.vs_last = Some(fit.slope); // line 34
            s.v_last = Some(v_curr); // line 35
        }
        s.pi = Some(plan.weights.clone()); // line 32 (in NewBest π = π_targ already)
        s.acting = Some(plan.weights.clone());
        Decision {
            branch: plan.branch,
            weights: plan.weights,
            v_curr,
            slope: fit.slope,
            intercept: fit.intercept,
            c_sca: plan.c_sca,
        }
    }
}
