//! The online SAC agent (Haarnoja et al. 2018, "SAC: algorithms and applications"), as used by
//! ConcertoRL §3.1–3.2: the PID owns the even 0.5 ms slots, this policy the odd ones; one
//! transition spans two slots. Written top to bottom CleanRL-style in [`Sac::update`].

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, LionConfig, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device, Tensor, TensorData};
use rand::Rng;
use rand_distr::StandardNormal;

use crate::actor::Actor;
use crate::alpha::Temperature;
use crate::config::{OptimizerKind, SacConfig};
use crate::critic::TwinCritic;
use crate::error::check_slice;
use crate::flat::{load_flat, to_flat};
use crate::layout::ObsLayout;
use crate::replay::{Batch, ReplayBuffer};
use crate::rng::{STREAM_ACT, STREAM_ACTOR_INIT, STREAM_CRITIC_INIT, STREAM_UPDATE, stream_rng};
use crate::spec::ActorSpec;
use crate::{ReplayExport, SacError};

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
pub struct Sac {
    cfg: SacConfig,
    spec: ActorSpec,
    obs_dim: usize,
    act_dim: usize,
    /// Plain device (inference, target critics, inputs).
    device: Device,
    /// Actor parameters, autodiff device.
    actor: Actor,
    /// Twin critics, autodiff device.
    critic: TwinCritic,
    /// Target critics, plain device.
    target: TwinCritic,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    temp: Temperature,
    replay: ReplayBuffer,
    batch: Batch,
    updates: u64,
    acts: u64,
    pushes: u64,
    credit: f64,
}

fn optimizer(cfg: &SacConfig) -> ModuleOptimizer {
    match cfg.optimizer {
        OptimizerKind::Adam => AdamConfig::new()
            .with_beta_1(cfg.adam_betas[0] as f32)
            .with_beta_2(cfg.adam_betas[1] as f32)
            .with_epsilon(cfg.adam_eps as f32)
            .init(),
        OptimizerKind::Lion => LionConfig::new()
            .with_beta_1(cfg.lion_betas[0] as f32)
            .with_beta_2(cfg.lion_betas[1] as f32)
            .init(),
    }
}

fn tensor2(v: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v, [rows, cols]), device)
}

fn normals(rng: &mut impl Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect()
}

fn scalar(t: Tensor<1>) -> Result<f32, SacError> {
    t.without_autodiff()
        .into_data()
        .try_into_vec::<f32>()
        .map_err(|e| SacError::Backend(format!("{e:?}")))?
        .first()
        .copied()
        .ok_or_else(|| SacError::Backend("empty scalar".into()))
}

const MAGIC: &[u8; 8] = b"CSAC\0\0\0\x01";

impl Sac {
    /// Builds an agent for `layout` (obs_dim = `layout.obs_dim()`) and `act_dim` actions on
    /// `device` (a plain device such as `Device::flex()`; autodiff is enabled internally).
    /// The `Concerto` actor needs `act_dim == layout.wings`.
    pub fn new(
        cfg: &SacConfig,
        layout: ObsLayout,
        act_dim: usize,
        device: &Device,
    ) -> Result<Self, SacError> {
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
        let device = device.clone().without_autodiff();
        let ad = device.clone().autodiff();
        let actor_w = spec.init_weights(&mut stream_rng(cfg.seed, STREAM_ACTOR_INIT, 0));
        let actor = Actor::from_flat(&spec, &actor_w, &ad);
        let critic = TwinCritic::new(
            obs_dim + act_dim,
            &cfg.critic_hidden,
            &mut stream_rng(cfg.seed, STREAM_CRITIC_INIT, 0),
            &ad,
        );
        // θ̄ ← θ at start.
        let target = critic.valid();
        Ok(Self {
            cfg: cfg.clone(),
            spec,
            obs_dim,
            act_dim,
            device,
            actor,
            critic,
            target,
            actor_opt: optimizer(cfg),
            critic_opt: optimizer(cfg),
            temp: Temperature::new(cfg.alpha_init),
            replay: ReplayBuffer::new(cfg.replay_capacity, obs_dim, act_dim)?,
            batch: Batch::default(),
            updates: 0,
            acts: 0,
            pushes: 0,
            credit: 0.0,
        })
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

    /// Runs every owed update ([`Sac::updates_due`]); returns the stats of the last one.
    pub fn maybe_update(&mut self) -> Result<Option<UpdateStats>, SacError> {
        let mut last = None;
        for _ in 0..self.updates_due() {
            last = Some(self.update()?);
        }
        Ok(last)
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
        self.temp.alpha() as f32
    }

    /// The replay buffer (read only).
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }

    /// Replay contents as plain vectors (for checkpoints).
    pub fn export_replay(&self) -> ReplayExport {
        self.replay.export()
    }

    /// Replaces the replay contents.
    pub fn import_replay(&mut self, e: &ReplayExport) -> Result<(), SacError> {
        self.replay.import(e)
    }

    /// One SAC gradient step: critics, actor, temperature, then Polyak averaging of the
    /// target critics. Consumes one unit of update credit (if any).
    pub fn update(&mut self) -> Result<UpdateStats, SacError> {
        if !self.ready() {
            return Err(SacError::NotReady {
                have: self.replay.len(),
                need: self.min_transitions(),
            });
        }
        let cfg = &self.cfg;
        let (b, od, ad) = (cfg.batch_size, self.obs_dim, self.act_dim);
        let dev = &self.device;

        // Minibatch B ~ D (uniform), and the two ε ~ N(0, I) of the reparameterisation trick,
        // all from this update's own seeded stream.
        let mut rng = stream_rng(cfg.seed, STREAM_UPDATE, self.updates);
        self.replay.sample_into(b, &mut rng, &mut self.batch);
        let eps_next = tensor2(normals(&mut rng, b * ad), b, ad, dev);
        let eps_pi = tensor2(normals(&mut rng, b * ad), b, ad, dev);
        let alpha = self.temp.alpha() as f32;
        let gamma = cfg.gamma as f32;
        let not_done_gamma: Vec<f32> = self.batch.done.iter().map(|d| gamma * (1.0 - d)).collect();

        let obs = tensor2(self.batch.obs.clone(), b, od, dev);
        let act = tensor2(self.batch.act.clone(), b, ad, dev);
        let next_obs = tensor2(self.batch.next_obs.clone(), b, od, dev);
        let rew = tensor2(self.batch.rew.clone(), b, 1, dev);
        let not_done_gamma = tensor2(not_done_gamma, b, 1, dev);

        // 1. Soft TD target, no gradient (plain-device copies of actor, target critics):
        //    y = r + γ (1 − d) [ min_j Q̄_j(s', a') − α log π(a'|s') ],  a' ~ π(·|s').
        let (next_a, next_logp) = self.actor.valid().sample(next_obs.clone(), eps_next);
        let next_v = self.target.min_q(next_obs, next_a) - next_logp.mul_scalar(alpha);
        let y = (rew + not_done_gamma * next_v).unsqueeze_dim::<3>(0);

        // 2. Critic loss J_Q(θ) = Σ_j E[(Q_θj(s, a) − y)²] (both critics in one [2, B, 1]).
        let q = self.critic.forward(obs.clone(), act);
        let critic_loss = (q - y).square().mean().mul_scalar(2.0);
        let critic_loss_v = scalar(critic_loss.clone())?;
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critic);
        self.critic = self
            .critic_opt
            .step(cfg.lr_critic, self.critic.clone(), grads);

        // 3. Actor loss J_π(φ) = E[α log π_φ(ã|s) − min_j Q_θj(s, ã)], ã = tanh(μ + σ ε),
        //    through the just-updated critics held constant (plain-device copy: gradients flow
        //    into ã only, not into θ).
        let (pi, logp) = self.actor.sample(obs.clone(), eps_pi);
        let q_pi = self.critic.valid().min_q(obs, pi);
        let q_mean = scalar(q_pi.clone().mean())?;
        let actor_loss = (logp.clone().mul_scalar(alpha) - q_pi).mean();
        let actor_loss_v = scalar(actor_loss.clone())?;
        let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
        self.actor = self.actor_opt.step(cfg.lr_actor, self.actor.clone(), grads);

        // 4. Temperature J(α) = E[−α (log π(ã|s) + H̄)] (CleanRL form), on log α:
        //    ∂J/∂log α = −α (E[log π] + H̄).
        let mean_logp = scalar(logp.mean())?;
        if cfg.learn_alpha {
            let g = -(alpha as f64) * (mean_logp as f64 + cfg.target_entropy);
            self.temp.step(cfg, g);
        }

        // 5. Polyak averaging θ̄ ← τ θ + (1 − τ) θ̄.
        self.target = self.target.clone().polyak(&self.critic, cfg.tau as f32);

        self.updates += 1;
        self.credit = (self.credit - 1.0).max(0.0);
        let stats = UpdateStats {
            critic_loss: critic_loss_v,
            actor_loss: actor_loss_v,
            alpha,
            entropy: -mean_logp,
            q_mean,
        };
        if !(critic_loss_v.is_finite() && actor_loss_v.is_finite() && mean_logp.is_finite()) {
            return Err(SacError::Diverged(format!("{stats:?}")));
        }
        Ok(stats)
    }

    /// Action for `obs` (learner side, burn forward at batch 1): `tanh(μ)` if `deterministic`,
    /// else a sample from the agent's own seeded exploration stream. Errors on a bad `obs`.
    pub fn try_act(&mut self, obs: &[f32], deterministic: bool) -> Result<Vec<f32>, SacError> {
        check_slice("obs", obs, self.obs_dim)?;
        let actor = self.actor.valid();
        let x = tensor2(obs.to_vec(), 1, self.obs_dim, &self.device);
        let a = if deterministic {
            actor.mean_action(x)
        } else {
            let mut rng = stream_rng(self.cfg.seed, STREAM_ACT, self.acts);
            self.acts += 1;
            let eps = tensor2(
                normals(&mut rng, self.act_dim),
                1,
                self.act_dim,
                &self.device,
            );
            actor.sample(x, eps).0
        };
        a.into_data()
            .try_into_vec::<f32>()
            .map_err(|e| SacError::Backend(format!("{e:?}")))
    }

    /// [`Sac::try_act`], returning the zero action (PID only) if `obs` is invalid.
    pub fn act(&mut self, obs: &[f32], deterministic: bool) -> Vec<f32> {
        self.try_act(obs, deterministic)
            .unwrap_or_else(|_| vec![0.0; self.act_dim])
    }

    /// All actor parameters as one flat vector, in the order documented in [`crate::spec`]
    /// (per layer: weight `[in, out]` row-major, then bias).
    pub fn actor_weights(&self) -> Vec<f32> {
        to_flat(&self.actor).unwrap_or_default()
    }

    /// Replaces the actor's weights (same order as [`Sac::actor_weights`]). Parameter ids are
    /// kept, so the optimiser's moments carry on with the new values.
    pub fn set_actor_weights(&mut self, w: &[f32]) -> Result<(), SacError> {
        check_slice("weights", w, self.spec.num_params())?;
        self.actor = load_flat(self.actor.clone(), w);
        Ok(())
    }

    /// Flat parameters of the online twin critics (visit order: all weights `[2, in, out]`,
    /// then all biases `[2, 1, out]`).
    pub fn critic_weights(&self) -> Vec<f32> {
        to_flat(&self.critic).unwrap_or_default()
    }

    /// Flat parameters of the target critics (same order as [`Sac::critic_weights`]).
    pub fn target_weights(&self) -> Vec<f32> {
        to_flat(&self.target).unwrap_or_default()
    }

    /// Checkpoint of the whole learning state except the replay buffer (see
    /// [`Sac::export_replay`]): actor, critics, target critics, both optimiser states (burn's
    /// `ModuleOptimizer::into_bytes`, Adam moments / Lion momentum included), log α and its
    /// optimiser state, and the counters. Random streams are derived from `(seed, counter)`
    /// (see `rng.rs`), so a restored agent continues bit-exactly.
    pub fn state_bytes(&self) -> Result<Vec<u8>, SacError> {
        let be = |e: burn::store::RecordError| SacError::Backend(e.to_string());
        let mut out = MAGIC.to_vec();
        for v in [
            self.obs_dim as u64,
            self.act_dim as u64,
            self.spec.num_params() as u64,
            self.updates,
            self.acts,
            self.pushes,
            self.temp.t,
        ] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for v in [self.credit, self.temp.log_alpha, self.temp.m, self.temp.v] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        let blobs: [Bytes; 5] = [
            self.actor.clone().into_record().into_bytes().map_err(be)?,
            self.critic.clone().into_record().into_bytes().map_err(be)?,
            self.target.clone().into_record().into_bytes().map_err(be)?,
            self.actor_opt.into_bytes().map_err(be)?,
            self.critic_opt.into_bytes().map_err(be)?,
        ];
        for blob in &blobs {
            out.extend_from_slice(&(blob.len() as u64).to_le_bytes());
            out.extend_from_slice(blob);
        }
        Ok(out)
    }

    /// Restores a [`Sac::state_bytes`] checkpoint into an agent built with the same config,
    /// layout and action size. All-or-nothing: on error the agent is unchanged.
    pub fn load_state_bytes(&mut self, bytes: &[u8]) -> Result<(), SacError> {
        let ck = |m: &str| SacError::Checkpoint(m.to_string());
        let be = |e: burn::store::RecordError| SacError::Checkpoint(e.to_string());
        let mut r = Reader { bytes, pos: 0 };
        if r.take(MAGIC.len()).ok_or_else(|| ck("truncated"))? != MAGIC {
            return Err(ck("not a concerto-sac checkpoint (bad magic / version)"));
        }
        let mut u = [0u64; 7];
        for x in &mut u {
            *x = r.u64().ok_or_else(|| ck("truncated header"))?;
        }
        let mut f = [0f64; 4];
        for x in &mut f {
            *x = f64::from_bits(r.u64().ok_or_else(|| ck("truncated header"))?);
        }
        if u[0] != self.obs_dim as u64
            || u[1] != self.act_dim as u64
            || u[2] != self.spec.num_params() as u64
        {
            return Err(ck(
                "checkpoint was made for another obs/action size or actor",
            ));
        }
        let mut blob = || -> Result<Bytes, SacError> {
            let n = r.u64().ok_or_else(|| ck("truncated blob length"))? as usize;
            let b = r.take(n).ok_or_else(|| ck("truncated blob"))?;
            Ok(Bytes::from_bytes_vec(b.to_vec()))
        };
        let (ba, bc, bt, boa, boc) = (blob()?, blob()?, blob()?, blob()?, blob()?);
        let actor = self
            .actor
            .clone()
            .try_load_record(ModuleRecord::from_bytes(ba).map_err(be)?)
            .map_err(be)?;
        let critic = self
            .critic
            .clone()
            .try_load_record(ModuleRecord::from_bytes(bc).map_err(be)?)
            .map_err(be)?;
        let target = self
            .target
            .clone()
            .try_load_record(ModuleRecord::from_bytes(bt).map_err(be)?)
            .map_err(be)?;
        let actor_opt = optimizer(&self.cfg).from_bytes(boa).map_err(be)?;
        let critic_opt = optimizer(&self.cfg).from_bytes(boc).map_err(be)?;
        self.actor = actor;
        self.critic = critic;
        self.target = target;
        self.actor_opt = actor_opt;
        self.critic_opt = critic_opt;
        self.updates = u[3];
        self.acts = u[4];
        self.pushes = u[5];
        self.temp = Temperature {
            log_alpha: f[1],
            m: f[2],
            v: f[3],
            t: u[6],
        };
        self.credit = f[0];
        Ok(())
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.pos.checked_add(n)?;
        let s = self.bytes.get(self.pos..end)?;
        self.pos = end;
        Some(s)
    }
    fn u64(&mut self) -> Option<u64> {
        let s = self.take(8)?;
        Some(u64::from_le_bytes(s.try_into().ok()?))
    }
}
