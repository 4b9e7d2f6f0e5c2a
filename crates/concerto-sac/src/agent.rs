//! The online SAC agent (Haarnoja et al. 2018, "SAC: algorithms and applications"), as used by
//! ConcertoRL §3.1–3.2: the PID owns the even 0.5 ms slots, this policy the odd ones; one
//! transition spans two slots. Written top to bottom CleanRL-style in [`Sac::update`].

use crate::config::SacConfig;
use crate::critic::init_critic;
use crate::error::check_slice;
use crate::optim::FlatOptimizer;
use crate::replay::{Batch, ReplayBuffer};
use crate::rng::{STREAM_ACT, STREAM_ACTOR_INIT, STREAM_CRITIC_INIT, stream_rng};
use crate::{ActorSpec, ObsLayout, Policy, ReplayExport, ReplayMark, ReplayRestore, SacError};

/// Diagnostics of one [`Sac::update`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateStats {
    /// `J_Q = E[(Q₁ − y)²] + E[(Q₂ − y)²]`.
    pub critic_loss: f32,
    /// `J_π = E[α log π(ã|s) − min_j Q_j(s, ã)]`.
    pub actor_loss: f32,
    /// Temperature α used in this update (before its own step).
    pub alpha: f32,
    /// Entropy estimate `−E[log π(ã|s)]` over the minibatch.
    pub entropy: f32,
    /// Mean of `min_j Q_j(s, ã)` over the minibatch.
    pub q_mean: f32,
}

/// Online soft actor-critic on flat `f32` observations / actions in `[-1, 1]`.
///
/// The parameters live as flat host vectors only (the checkpoint format, stepped by the host-side
/// [`FlatOptimizer`]); an update stacks them into arrays with a leading network axis for its
/// forward and written-out backward passes (`pass/`, matmuls on `gemm`) and reads the gradients
/// back.
pub struct Sac {
    pub(crate) cfg: SacConfig,
    pub(crate) spec: ActorSpec,
    pub(crate) obs_dim: usize,
    pub(crate) act_dim: usize,
    pub(crate) actor_w: Vec<f32>,
    pub(crate) critic_w: Vec<f32>,
    pub(crate) target_w: Vec<f32>,
    pub(crate) actor_opt: FlatOptimizer,
    pub(crate) critic_opt: FlatOptimizer,
    pub(crate) alpha_opt: FlatOptimizer,
    /// `[log α]`.
    pub(crate) log_alpha: Vec<f32>,
    /// Plain-f32 copy of the actor for `act`, rebuilt lazily after weight changes.
    pub(crate) policy: Option<Policy>,
    pub(crate) replay: ReplayBuffer,
    pub(crate) batch: Batch,
    pub(crate) updates: u64,
    /// Updates abandoned because a loss or gradient was not finite (see [`Sac::update`]).
    pub(crate) skipped: u64,
    acts: u64,
    pushes: u64,
    credit: f64,
    /// Threads an update runs on ([`Sac::set_threads`]).
    pub(crate) threads: usize,
}

const MAGIC: &[u8; 8] = b"CSAC\0\0\0\x03";

/// `f()` on one of rayon's pool threads when an update runs on several (`threads > 1`), on the
/// calling thread otherwise. All the owed updates of one call then take one hand-over from the
/// caller to the pool and back (a sleep and a wake-up), and each update's join of its two halves
/// stays inside the pool. Nested calls run inline (already on the pool).
fn on_pool<R: Send>(threads: usize, f: impl FnOnce() -> R + Send) -> R {
    if threads > 1 {
        rayon::scope(|_| f())
    } else {
        f()
    }
}

impl Sac {
    /// Builds an agent for `layout` (obs_dim = `layout.obs_dim()`) and `act_dim` actions.
    /// The `Concerto` actor needs `act_dim == layout.wings`.
    pub fn new(cfg: &SacConfig, layout: ObsLayout, act_dim: usize) -> Result<Self, SacError> {
        cfg.validate()?;
        let spec = cfg.actor_spec(layout, act_dim);
        spec.validate()?;
        if cfg.actor == crate::ActorKind::Concerto && act_dim != layout.wings {
            return Err(SacError::Config(format!(
                "Concerto actor needs act_dim == wings ({}), got {act_dim}",
                layout.wings
            )));
        }
        let obs_dim = layout.obs_dim();
        let actor_w = spec.init_weights(&mut stream_rng(cfg.seed, STREAM_ACTOR_INIT, 0));
        let critic_w = init_critic(
            obs_dim + act_dim,
            &cfg.critic_hidden,
            &mut stream_rng(cfg.seed, STREAM_CRITIC_INIT, 0),
        );
        Ok(Self {
            spec,
            obs_dim,
            act_dim,
            actor_opt: FlatOptimizer::new(cfg, cfg.lr_actor, actor_w.len()),
            critic_opt: FlatOptimizer::new(cfg, cfg.lr_critic, critic_w.len()),
            alpha_opt: FlatOptimizer::new(cfg, cfg.lr_alpha, 1),
            log_alpha: vec![cfg.alpha_init.ln() as f32],
            // θ̄ ← θ at start.
            target_w: critic_w.clone(),
            actor_w,
            critic_w,
            policy: None,
            replay: ReplayBuffer::new(cfg.replay_capacity, obs_dim, act_dim)?,
            batch: Batch::default(),
            updates: 0,
            skipped: 0,
            acts: 0,
            pushes: 0,
            credit: 0.0,
            threads: 1,
            cfg: cfg.clone(),
        })
    }

    /// Run each update on `n` threads of rayon's pool (1 = on the calling thread). With `n ≥ 2`
    /// the critic half (TD target, critic gradient and step) and the actor half (actor
    /// gradient) run at once, the actor scored by the critics as they were before this update's
    /// critic step; each half splits the minibatch's rows into ⌈n/2⌉ or ⌊n/2⌋ shares, added in
    /// share order. The result depends on `n` but not on timing: one `n`, one trajectory.
    pub fn set_threads(&mut self, n: usize) {
        self.threads = n.max(1);
    }

    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The configuration the agent was built with.
    pub fn config(&self) -> &SacConfig {
        &self.cfg
    }

    /// The actor architecture (with it and [`Sac::actor_weights`] a [`crate::Policy`] is built).
    pub fn actor_spec(&self) -> &ActorSpec {
        &self.spec
    }

    /// Stores one transition. `reward` is the raw reward of eq. 98 (e.g. `−¼Σ|E_i|` averaged
    /// over the two 0.5 ms steps); the stored value is `reward_scale · reward`, plus
    /// `terminal_penalty` when `done`. `done` means a true termination (|E| > 90°, §3.5): no
    /// bootstrap from `next_obs`. Validates lengths and finiteness; nothing is stored on error.
    pub fn push(
        &mut self,
        obs: &[f32],
        act: &[f32],
        reward: f32,
        next_obs: &[f32],
        done: bool,
    ) -> Result<(), SacError> {
        check_slice("reward", &[reward], 1)?;
        let mut r = self.cfg.reward_scale * reward as f64;
        if done {
            r += self.cfg.terminal_penalty;
        }
        self.replay.push(obs, act, r as f32, next_obs, done)?;
        self.pushes += 1;
        if self.ready() {
            self.credit += self.cfg.updates_per_transition;
        }
        Ok(())
    }

    /// Transitions needed before updates start: `max(learning_starts, batch_size)`.
    pub fn min_transitions(&self) -> usize {
        self.cfg.learning_starts.max(self.cfg.batch_size)
    }

    /// True once the replay buffer holds [`Sac::min_transitions`].
    pub fn ready(&self) -> bool {
        self.replay.len() >= self.min_transitions()
    }

    /// Gradient steps owed by the update-to-data ratio (credit accrues per push once ready).
    pub fn updates_due(&self) -> usize {
        if self.ready() {
            self.credit.floor() as usize
        } else {
            0
        }
    }

    /// Update credit not yet spent (fractional; [`Sac::updates_due`] is its floor once ready).
    pub fn owed_credit(&self) -> f64 {
        self.credit
    }

    /// Forgive credit above `max` (a real-time learner that cannot keep up must not owe an
    /// unbounded backlog: Reverb's error buffer); returns the credit forgiven.
    pub fn cap_credit(&mut self, max: f64) -> f64 {
        let over = (self.credit - max.max(0.0)).max(0.0);
        self.credit -= over;
        over
    }

    /// Runs every owed update ([`Sac::updates_due`]); returns the stats of the last one that
    /// succeeded. A diverged update ([`SacError::Diverged`]) is skipped and counted in
    /// [`Sac::num_skipped`], not returned: online training goes on, and whoever publishes
    /// decides what to do with a policy that stopped improving (the composer's job).
    pub fn maybe_update(&mut self) -> Result<Option<UpdateStats>, SacError> {
        Ok(Sac::maybe_update_group(&mut [self])?.pop().flatten())
    }

    /// Updates skipped so far because a loss or gradient was not finite.
    pub fn num_skipped(&self) -> u64 {
        self.skipped
    }

    /// Number of gradient updates done so far.
    pub fn num_updates(&self) -> u64 {
        self.updates
    }

    /// Number of transitions pushed so far (including overwritten ones).
    pub fn num_pushes(&self) -> u64 {
        self.pushes
    }

    /// Current temperature α.
    pub fn alpha(&self) -> f32 {
        self.log_alpha[0].exp()
    }

    /// The replay buffer (read only).
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }

    /// Replay contents as plain vectors, oldest first: a full copy of the ring. Incremental
    /// checkpoints use [`ReplayBuffer::rows_since`] on [`Sac::replay`] instead, which copies
    /// nothing.
    pub fn export_replay(&self) -> ReplayExport {
        self.replay.export()
    }

    /// Starts rebuilding the replay ring slot for slot from a checkpoint (see
    /// [`ReplayBuffer::restore`]); the rest of the agent is restored by
    /// [`Sac::load_state_bytes`].
    pub fn restore_replay(&mut self, mark: &ReplayMark) -> Result<ReplayRestore<'_>, SacError> {
        self.replay.restore(mark)
    }

    /// Replaces the replay contents.
    pub fn import_replay(&mut self, e: &ReplayExport) -> Result<(), SacError> {
        self.replay.import(e)
    }

    /// One SAC gradient step: critics, actor, temperature, then Polyak averaging of the
    /// target critics (`update.rs`). Consumes one unit of update credit (if any).
    ///
    /// A non-finite loss or gradient returns [`SacError::Diverged`] before the optimiser step
    /// it would poison: no weight changes if the critic loss is bad; if only the actor's is,
    /// the critics have already stepped, the actor, α and targets have not. Either way the
    /// attempt consumes its credit and is counted in [`Sac::num_skipped`], so the next attempt
    /// draws a fresh minibatch.
    pub fn update(&mut self) -> Result<UpdateStats, SacError> {
        Sac::update_group(&mut [self])?
            .pop()
            .ok_or_else(|| SacError::Internal("empty group".into()))?
    }

    /// True if `self` and `other` can share a group update ([`Sac::update_group`]): same
    /// observation layout, action size, actor and critic architecture, minibatch size.
    /// Learning rates, γ, τ, α, seeds and replay may all differ.
    pub fn same_shape(&self, other: &Sac) -> bool {
        self.spec == other.spec
            && self.act_dim == other.act_dim
            && self.cfg.critic_hidden == other.cfg.critic_hidden
            && self.cfg.batch_size == other.cfg.batch_size
            && self.threads == other.threads
    }

    /// One gradient step for every agent of `group` at once, as one graph with a leading
    /// experiment axis (`update.rs`): each agent's result is what its own [`Sac::update`] would
    /// give, bit for bit (`tests::group_update_equals_solo`). Per agent `Ok(stats)`,
    /// `Err(NotReady)` (nothing done, no credit consumed) or `Err(Diverged)` (as
    /// [`Sac::update`]). The outer error: agents of different shapes
    /// ([`Sac::same_shape`]), or a backend failure.
    pub fn update_group(
        group: &mut [&mut Sac],
    ) -> Result<Vec<Result<UpdateStats, SacError>>, SacError> {
        if let Some((first, rest)) = group.split_first()
            && let Some(other) = rest.iter().find(|s| !first.same_shape(s))
        {
            return Err(SacError::Config(format!(
                "a group update needs agents of one shape; {:?} / critic {:?} / batch {} differs from {:?} / critic {:?} / batch {}",
                first.spec.kind,
                first.cfg.critic_hidden,
                first.cfg.batch_size,
                other.spec.kind,
                other.cfg.critic_hidden,
                other.cfg.batch_size
            )));
        }
        let mut results: Vec<Option<Result<UpdateStats, SacError>>> = Vec::new();
        let mut ready: Vec<&mut Sac> = Vec::new();
        for s in group.iter_mut() {
            if s.ready() {
                results.push(None);
                ready.push(&mut **s);
            } else {
                results.push(Some(Err(SacError::NotReady {
                    have: s.replay.len(),
                    need: s.min_transitions(),
                })));
            }
        }
        let mut stepped = if ready.is_empty() {
            Vec::new()
        } else {
            let threads = ready[0].threads;
            on_pool(threads, || crate::update::step(&mut ready))?
        }
        .into_iter();
        for (s, slot) in ready
            .iter_mut()
            .zip(results.iter_mut().filter(|r| r.is_none()))
        {
            let out = stepped
                .next()
                .ok_or_else(|| SacError::Internal("missing group result".into()))?;
            s.credit = (s.credit - 1.0).max(0.0);
            match out {
                Ok(_) => s.updates += 1,
                Err(SacError::Diverged(_)) => s.skipped += 1,
                Err(_) => {}
            }
            *slot = Some(out);
        }
        Ok(results.into_iter().flatten().collect())
    }

    /// Runs every owed update ([`Sac::updates_due`]) of every agent of `group`, the agents
    /// that owe an update stepping together; returns each agent's last successful stats (as
    /// [`Sac::maybe_update`] would for each).
    pub fn maybe_update_group(
        group: &mut [&mut Sac],
    ) -> Result<Vec<Option<UpdateStats>>, SacError> {
        Sac::maybe_update_group_at_most(group, usize::MAX)
    }

    /// [`Sac::maybe_update_group`], but at most `limit` updates per agent: the rest stays owed
    /// (a real-time learner runs a few, then looks for new batches).
    pub fn maybe_update_group_at_most(
        group: &mut [&mut Sac],
        limit: usize,
    ) -> Result<Vec<Option<UpdateStats>>, SacError> {
        let due: Vec<usize> = group.iter().map(|s| s.updates_due().min(limit)).collect();
        let threads = group.iter().map(|s| s.threads).max().unwrap_or(1);
        // All the owed updates in one hand-over to the pool (see `on_pool`), not one each.
        on_pool(threads, || Sac::run_due(group, &due))
    }

    /// `due[i]` updates of agent `i`, round by round, the agents owing one stepping together.
    fn run_due(
        group: &mut [&mut Sac],
        due: &[usize],
    ) -> Result<Vec<Option<UpdateStats>>, SacError> {
        let mut last = vec![None; group.len()];
        for round in 0..due.iter().copied().max().unwrap_or(0) {
            let mut members: Vec<&mut Sac> = Vec::new();
            let mut index = Vec::new();
            for (i, s) in group.iter_mut().enumerate() {
                if due[i] > round {
                    members.push(&mut **s);
                    index.push(i);
                }
            }
            for (i, out) in index.into_iter().zip(Sac::update_group(&mut members)?) {
                match out {
                    Ok(st) => last[i] = Some(st),
                    Err(SacError::Diverged(_)) => {}
                    Err(e) => return Err(e),
                }
            }
        }
        Ok(last)
    }

    fn policy(&mut self) -> Result<&Policy, SacError> {
        if self.policy.is_none() {
            self.policy = Some(Policy::from_weights(&self.spec, &self.actor_w)?);
        }
        self.policy
            .as_ref()
            .ok_or_else(|| SacError::Internal("policy cache".into()))
    }

    /// Action for `obs` (learner side): `tanh(μ)` if `deterministic`, else a sample from the
    /// agent's own seeded exploration stream (`ε` of call `k` from `(seed, act, k)`). Runs the
    /// plain-f32 [`Policy`] forward on the current weights. Errors on a bad `obs`.
    pub fn try_act(&mut self, obs: &[f32], deterministic: bool) -> Result<Vec<f32>, SacError> {
        check_slice("obs", obs, self.obs_dim)?;
        let mut out = vec![0.0; self.act_dim];
        let mut rng = (!deterministic).then(|| stream_rng(self.cfg.seed, STREAM_ACT, self.acts));
        if rng.is_some() {
            self.acts += 1;
        }
        self.policy()?.act_into(obs, rng.as_mut(), &mut out)?;
        Ok(out)
    }

    /// [`Sac::try_act`], returning the zero action (PID only) if `obs` is invalid.
    pub fn act(&mut self, obs: &[f32], deterministic: bool) -> Vec<f32> {
        self.try_act(obs, deterministic)
            .unwrap_or_else(|_| vec![0.0; self.act_dim])
    }

    /// All actor parameters as one flat vector, in the flat order documented on [`ActorSpec`] (concerto-policy)
    /// (per layer: weight `[in, out]` row-major, then bias).
    pub fn actor_weights(&self) -> Vec<f32> {
        self.actor_w.clone()
    }

    /// Replaces the actor's weights (same order as [`Sac::actor_weights`]). The optimiser's
    /// moments carry on with the new values.
    pub fn set_actor_weights(&mut self, w: &[f32]) -> Result<(), SacError> {
        check_slice("weights", w, self.spec.num_params())?;
        self.actor_w.copy_from_slice(w);
        self.policy = None;
        Ok(())
    }

    /// Flat parameters of the online twin critics (order documented in `critic.rs`).
    pub fn critic_weights(&self) -> Vec<f32> {
        self.critic_w.clone()
    }

    /// Flat parameters of the target critics (same order as [`Sac::critic_weights`]).
    pub fn target_weights(&self) -> Vec<f32> {
        self.target_w.clone()
    }

    /// Checkpoint of the whole learning state except the replay buffer (see
    /// [`Sac::export_replay`]): actor, critics, target critics, the optimiser states of all
    /// three (Adam moments / Lion momentum and step counts), log α, and the counters. Random
    /// streams are derived from `(seed, counter)` (see `rng.rs`), so a restored agent
    /// continues bit-exactly. Little-endian binary, versioned by a magic header.
    pub fn state_bytes(&self) -> Vec<u8> {
        use bytes::BufMut;
        let floats: usize = self.vectors().iter().map(|v| v.len()).sum();
        let mut out = Vec::with_capacity(MAGIC.len() + 8 * 20 + 4 * floats);
        out.put_slice(MAGIC);
        let u = [
            self.obs_dim as u64,
            self.act_dim as u64,
            self.updates,
            self.acts,
            self.pushes,
            self.actor_opt.t,
            self.critic_opt.t,
            self.alpha_opt.t,
            self.credit.to_bits(),
            self.skipped,
        ];
        for v in u {
            out.put_u64_le(v);
        }
        for v in self.vectors() {
            out.put_u64_le(v.len() as u64);
            for &x in v {
                out.put_f32_le(x);
            }
        }
        out
    }

    /// Every weight, moment and log α is finite (a state [`Sac::load_state_bytes`] accepts).
    pub fn is_finite(&self) -> bool {
        self.vectors()
            .iter()
            .all(|v| v.iter().all(|x| x.is_finite()))
    }

    /// The flat vectors of a checkpoint, in file order.
    fn vectors(&self) -> [&Vec<f32>; 10] {
        [
            &self.actor_w,
            &self.critic_w,
            &self.target_w,
            &self.actor_opt.m,
            &self.actor_opt.v,
            &self.critic_opt.m,
            &self.critic_opt.v,
            &self.alpha_opt.m,
            &self.alpha_opt.v,
            &self.log_alpha,
        ]
    }

    /// Restores a [`Sac::state_bytes`] checkpoint into an agent built with the same config,
    /// layout and action size. All-or-nothing: on error the agent is unchanged.
    pub fn load_state_bytes(&mut self, bytes: &[u8]) -> Result<(), SacError> {
        use bytes::Buf;
        let ck = |m: &str| SacError::Checkpoint(m.to_string());
        let mut r: &[u8] = bytes;
        if !r.starts_with(MAGIC) {
            return Err(ck("not a concerto-sac checkpoint (bad magic / version)"));
        }
        r.advance(MAGIC.len());
        let mut u = [0u64; 10];
        for x in &mut u {
            *x = r.try_get_u64_le().map_err(|_| ck("truncated header"))?;
        }
        if u[0] != self.obs_dim as u64 || u[1] != self.act_dim as u64 {
            return Err(ck("checkpoint was made for another obs / action size"));
        }
        let expected: Vec<usize> = self.vectors().iter().map(|v| v.len()).collect();
        let mut vs: Vec<Vec<f32>> = Vec::with_capacity(expected.len());
        for &n in &expected {
            let len = r
                .try_get_u64_le()
                .map_err(|_| ck("truncated vector length"))?;
            if len != n as u64 {
                return Err(ck("checkpoint was made for another network architecture"));
            }
            // The length matches this agent's own vector, so it is checked before allocating.
            if r.remaining() < n.checked_mul(4).ok_or_else(|| ck("bad length"))? {
                return Err(ck("truncated vector"));
            }
            let v: Vec<f32> = (0..n).map(|_| r.get_f32_le()).collect();
            if v.iter().any(|x| !x.is_finite()) {
                return Err(ck("checkpoint holds non-finite values"));
            }
            vs.push(v);
        }
        if r.has_remaining() {
            return Err(ck("trailing bytes after checkpoint"));
        }
        let mut it = vs.into_iter();
        let mut next = || it.next().unwrap_or_default();
        self.actor_w = next();
        self.critic_w = next();
        self.target_w = next();
        self.actor_opt.m = next();
        self.actor_opt.v = next();
        self.critic_opt.m = next();
        self.critic_opt.v = next();
        self.alpha_opt.m = next();
        self.alpha_opt.v = next();
        self.log_alpha = next();
        self.updates = u[2];
        self.acts = u[3];
        self.pushes = u[4];
        self.actor_opt.t = u[5];
        self.critic_opt.t = u[6];
        self.alpha_opt.t = u[7];
        self.credit = f64::from_bits(u[8]);
        self.skipped = u[9];
        self.policy = None;
        Ok(())
    }
}
