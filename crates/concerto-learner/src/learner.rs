//! The learner: replay + SAC + the publish step.

use std::collections::VecDeque;

use concerto_composer::{Composer, ComposerConfig, RewardWindow};
use concerto_policy::Transition;
use concerto_sac::{ObsLayout, Sac, SacConfig, UpdateStats};
use serde::{Deserialize, Serialize};

use crate::lineage::WarmSource;
use crate::{LearnerError, Lineage};

/// Who sets the pace of an experiment: its learner or the wall clock of its benches.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pace {
    /// Every batch's owed updates run before the next batch is taken: the update-to-data ratio
    /// holds exactly and a host that sends faster waits for the learner (simulated benches,
    /// where time waits; one seed gives one run).
    #[default]
    Learner,
    /// A batch is stored and answered at once; updates run in the time between batches, at most
    /// as many as the ratio owes (a ceiling, not a promise), and a backlog beyond
    /// `max_lag_transitions` is forgiven (counted). For a real bench, which cannot wait. The
    /// updates done depend on timing, so such a run is not reproducible bit for bit.
    Realtime,
}

/// How often the learner publishes; whether the composer decides; who sets the pace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Publish SAC's current actor every this many gradient updates (workers act with it).
    pub publish_every_updates: u64,
    /// The rule-based policy composer (Algorithm 2); `None` = publish whatever SAC produced.
    pub composer: Option<ComposerConfig>,
    /// `learner` (the default) or `realtime` ([`Pace`]).
    pub pace: Pace,
    /// With `pace = "realtime"`: the most transitions stored and not yet trained on, in the
    /// ratio's terms (owed updates ÷ updates_per_transition). Beyond it the owed updates are
    /// forgiven, so a learner slower than its benches trains on recent data instead of owing an
    /// ever-growing backlog (the error buffer of Reverb's `SampleToInsertRatio`).
    pub max_lag_transitions: u64,
    /// Cores one update of this experiment runs on (rayon's pool, shared by every experiment of
    /// the process, so they never oversubscribe the machine): from 2 on, its critic and actor
    /// halves at once, the actor scored by the critics before the update's critic step
    /// (`concerto_sac::Sac::set_threads`). One seed and one `threads` give one run; another
    /// `threads` gives another.
    pub threads: usize,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            publish_every_updates: 100,
            composer: Some(ComposerConfig::default()),
            pace: Pace::Learner,
            max_lag_transitions: 2048,
            threads: 1,
        }
    }
}

/// How well the learner keeps pace with what it is sent.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PaceStats {
    /// Updates attempted ÷ transitions that earned update credit: the configured
    /// `updates_per_transition` when the learner keeps up, less when it does not.
    pub achieved_updates_per_transition: f64,
    /// Transitions stored and not yet trained on, in the ratio's terms (owed updates ÷ ratio).
    pub lag_transitions: f64,
    /// Updates forgiven because the backlog passed `max_lag_transitions` (realtime pace only).
    pub forgone_updates: f64,
}

/// A policy version to store and hand to workers.
#[derive(Debug, Clone, PartialEq)]
pub struct Publication {
    pub weights: Vec<f32>,
    pub lineage: Lineage,
}

/// Most agents in one group update. A group shares each tensor op's dispatch; past three
/// experiments its activations outgrow the core's L2 cache and the update gets slower per
/// experiment (`concerto bench sac --experiments E`, one core, three interleaved rounds: total
/// updates/s at E = 2 1.01× E = 1, E = 3 1.01×, E = 12 0.80×; docs/performance.md).
pub const GROUP_LIMIT: usize = 2;

/// The learner role.
pub struct Learner {
    cfg: LearnerConfig,
    pub(crate) sac: Sac,
    pub(crate) composer: Option<(Composer, RewardWindow)>,
    pub(crate) version: u64,
    pub(crate) updates_at_publish: u64,
    pub(crate) accepted: u64,
    last_stats: Option<UpdateStats>,
    pub(crate) pending_initial: bool,
    /// The source of the initial actor when it was set by [`Learner::warm_start`].
    warm: Option<WarmSource>,
    /// Update credit forgiven by the realtime pace ([`PaceStats::forgone_updates`]).
    pub(crate) forgone_credit: f64,
}

impl Learner {
    pub fn new(
        cfg: LearnerConfig,
        sac_cfg: &SacConfig,
        layout: ObsLayout,
    ) -> Result<Self, LearnerError> {
        let mut sac = Sac::new(sac_cfg, layout, 4)?;
        sac.set_threads(cfg.threads);
        let composer = match &cfg.composer {
            Some(c) => {
                c.validate()?;
                Some((Composer::new(c.clone()), RewardWindow::from_config(c)))
            }
            None => None,
        };
        Ok(Learner {
            cfg,
            sac,
            composer,
            version: 0,
            updates_at_publish: 0,
            accepted: 0,
            last_stats: None,
            pending_initial: true,
            warm: None,
            forgone_credit: 0.0,
        })
    }

    /// Start from a stored actor: `weights` (flat, in the order of `ActorSpec`) become SAC's actor
    /// and the initial version (branch `warm_start`, its lineage naming `from`). Only the actor is
    /// carried: the critics, α and the optimiser's moments start fresh, and replay empty. Before
    /// the initial version is published only.
    pub fn warm_start(&mut self, weights: &[f32], from: WarmSource) -> Result<(), LearnerError> {
        if !self.pending_initial {
            return Err(LearnerError::Invalid(
                "a warm start sets the initial version: this learner has published already".into(),
            ));
        }
        self.sac.set_actor_weights(weights)?;
        self.warm = Some(from);
        Ok(())
    }

    pub fn config(&self) -> &LearnerConfig {
        &self.cfg
    }

    pub fn pace(&self) -> Pace {
        self.cfg.pace
    }

    /// After storing transitions: with the realtime pace, forgive the credit beyond
    /// `max_lag_transitions`.
    pub(crate) fn bound_backlog(&mut self) {
        if self.cfg.pace == Pace::Realtime {
            let ratio = self.sac.config().updates_per_transition;
            let max = self.cfg.max_lag_transitions as f64 * ratio;
            self.forgone_credit += self.sac.cap_credit(max);
        }
    }

    /// Achieved ratio, lag and forgiven updates ([`PaceStats`]).
    pub fn pace_stats(&self) -> PaceStats {
        let ratio = self.sac.config().updates_per_transition;
        let done = (self.sac.num_updates() + self.sac.num_skipped()) as f64;
        let owed = self.sac.owed_credit();
        let earned = done + owed + self.forgone_credit;
        PaceStats {
            achieved_updates_per_transition: if earned > 0.0 {
                ratio * done / earned
            } else {
                0.0
            },
            lag_transitions: if ratio > 0.0 { owed / ratio } else { 0.0 },
            forgone_updates: self.forgone_credit,
        }
    }

    /// Run at most `limit` of the owed updates (the realtime pace runs a few between batches);
    /// returns how many were attempted.
    pub fn train_at_most(&mut self, limit: usize) -> Result<u64, LearnerError> {
        let before = self.sac.num_updates() + self.sac.num_skipped();
        let stats = Sac::maybe_update_group_at_most(&mut [&mut self.sac], limit)?;
        if let Some(Some(s)) = stats.into_iter().next() {
            self.last_stats = Some(s);
        }
        Ok(self.sac.num_updates() + self.sac.num_skipped() - before)
    }

    /// Whether owed updates are waiting.
    pub fn updates_due(&self) -> bool {
        self.sac.updates_due() > 0
    }

    pub fn sac(&self) -> &Sac {
        &self.sac
    }

    /// Latest published version (0 before the first).
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Transitions accepted into replay so far.
    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    pub fn last_stats(&self) -> Option<UpdateStats> {
        self.last_stats
    }

    /// Put a batch into replay. The whole batch is checked first: a malformed transition rejects the
    /// batch and nothing of it is stored.
    pub fn ingest(&mut self, batch: &[Transition]) -> Result<usize, LearnerError> {
        let layout_dim = self.sac.actor_spec().layout.obs_dim();
        for (index, t) in batch.iter().enumerate() {
            let bad = |reason: String| LearnerError::BadTransition { index, reason };
            if t.obs.len() != layout_dim || t.next_obs.len() != layout_dim {
                return Err(bad(format!(
                    "observation length {} / {} (expected {layout_dim})",
                    t.obs.len(),
                    t.next_obs.len()
                )));
            }
            if t.action.len() != 4 {
                return Err(bad(format!(
                    "action length {} (expected 4)",
                    t.action.len()
                )));
            }
            if !t.reward.is_finite()
                || t.obs
                    .iter()
                    .chain(&t.next_obs)
                    .chain(&t.action)
                    .any(|v| !v.is_finite())
            {
                return Err(bad("non-finite value".into()));
            }
            if t.action.iter().any(|a| a.abs() > 1.0) {
                return Err(bad("action outside [-1, 1]".into()));
            }
        }
        for t in batch {
            self.sac
                .push(&t.obs, &t.action, t.reward, &t.next_obs, t.done)?;
            if let Some((_, w)) = self.composer.as_mut() {
                w.push(-f64::from(t.reward));
            }
        }
        self.accepted += batch.len() as u64;
        self.bound_backlog();
        Ok(batch.len())
    }

    /// Run the gradient updates owed by the update-to-data ratio.
    pub fn train(&mut self) -> Result<Option<UpdateStats>, LearnerError> {
        let before = self.sac.num_updates();
        Learner::train_together(&mut [self])?;
        Ok(self.last_stats.filter(|_| self.sac.num_updates() > before))
    }

    /// [`Learner::train`] for several learners: the agents of one shape
    /// ([`Sac::same_shape`]) run their owed updates as group updates of at most
    /// [`GROUP_LIMIT`] agents, each agent's result exactly its solo one
    /// ([`Sac::maybe_update_group`]).
    pub fn train_together(learners: &mut [&mut Learner]) -> Result<(), LearnerError> {
        let mut pending: VecDeque<&mut Learner> = learners.iter_mut().map(|l| &mut **l).collect();
        while let Some(first) = pending.pop_front() {
            // The first learners (in the caller's order) of the first's shape join it.
            let mut group = vec![first];
            let mut rest = VecDeque::with_capacity(pending.len());
            while let Some(l) = pending.pop_front() {
                if group.len() < GROUP_LIMIT && l.sac.same_shape(&group[0].sac) {
                    group.push(l);
                } else {
                    rest.push_back(l);
                }
            }
            pending = rest;
            let mut sacs: Vec<&mut Sac> = group.iter_mut().map(|l| &mut l.sac).collect();
            let stats = Sac::maybe_update_group(&mut sacs)?;
            for (l, s) in group.into_iter().zip(stats) {
                if s.is_some() {
                    l.last_stats = s;
                }
            }
        }
        Ok(())
    }

    /// The one publish step. The first call publishes the initial actor; afterwards, when a composer
    /// window is due, Algorithm 2 decides the weights (and SAC's actor is set to them, line 32:
    /// π ← π_targ); otherwise SAC's actor is published every `publish_every_updates` updates,
    /// except with a guarded composer, which publishes only its own decisions.
    pub fn maybe_publish(&mut self) -> Result<Option<Publication>, LearnerError> {
        if self.pending_initial {
            self.pending_initial = false;
            let w = self.sac.actor_weights();
            if let Some((c, _)) = self.composer.as_mut() {
                c.note_published(&w);
            }
            let branch = if self.warm.is_some() {
                "warm_start"
            } else {
                "init"
            };
            return Ok(Some(self.publish(w, Vec::new(), branch.into(), None)));
        }
        if let Some((composer, window)) = self.composer.as_mut()
            && window.is_due()
        {
            let pi = self.sac.actor_weights();
            let d = composer.compose(window.as_slice(), &pi)?;
            window.mark_composed();
            tracing::info!(
                branch = d.branch.as_str(),
                v_curr = d.v_curr,
                slope = d.slope,
                "composer decision"
            );
            if d.weights != pi {
                self.sac.set_actor_weights(&d.weights)?;
            }
            let stats = (d.v_curr, d.slope, d.intercept, d.c_sca);
            let parents = vec![self.version];
            return Ok(Some(self.publish(
                d.weights,
                parents,
                d.branch.as_str().to_string(),
                Some(stats),
            )));
        }
        // A guarded composer publishes one policy per window; SAC trains on between its decisions.
        if self
            .composer
            .as_ref()
            .is_some_and(|(c, _)| c.publishes_only_decisions())
        {
            return Ok(None);
        }
        let updates = self.sac.num_updates();
        if updates >= self.updates_at_publish + self.cfg.publish_every_updates {
            let parents = vec![self.version];
            return Ok(Some(self.publish(
                self.sac.actor_weights(),
                parents,
                "sac".into(),
                None,
            )));
        }
        Ok(None)
    }

    fn publish(
        &mut self,
        weights: Vec<f32>,
        parents: Vec<u64>,
        branch: String,
        stats: Option<(f64, f64, f64, Option<f64>)>,
    ) -> Publication {
        self.version += 1;
        self.updates_at_publish = self.sac.num_updates();
        let lineage = Lineage {
            version: self.version,
            parents,
            branch,
            v_curr: stats.map(|s| s.0),
            slope: stats.map(|s| s.1),
            intercept: stats.map(|s| s.2),
            c_sca: stats.and_then(|s| s.3),
            learner_updates: self.sac.num_updates(),
            transitions: self.accepted,
            from: if self.version == 1 {
                self.warm.clone()
            } else {
                None
            },
        };
        Publication { weights, lineage }
    }
}
