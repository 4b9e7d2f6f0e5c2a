//! Every SAC hyper-parameter in one serde struct, with the two named presets.
//!
//! `SacConfig::paper()` is ConcertoRL §4.1 verbatim; `SacConfig::default()` is what the torch
//! prototype (`shared/rl-prototype.md`) found to learn on this plant. Loading from TOML is the
//! caller's job: `toml::from_str::<SacConfig>(s)` works with partial tables (`#[serde(default)]`),
//! missing keys take the `default()` values.

use serde::{Deserialize, Serialize};

use crate::SacError;
use crate::{ActorKind, ObsLayout};

/// Which optimiser updates actor and critics (and the scalar log α).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// Lion (sign momentum), the optimiser named in §4.1.
    Lion,
    /// Adam, what worked in the prototype.
    Adam,
}

/// All hyper-parameters of the agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Optimiser for actor, critics and log α (§4.1: Lion).
    pub optimizer: OptimizerKind,
    /// Actor learning rate (§4.1: 0.015; prototype: 3e-4).
    pub lr_actor: f64,
    /// Critic learning rate (§4.1: 0.0015; prototype: 1e-3).
    pub lr_critic: f64,
    /// Learning rate of log α (not given by the paper; prototype: 1e-3).
    pub lr_alpha: f64,
    /// Adam β₁, β₂.
    pub adam_betas: [f64; 2],
    /// Adam ε (torch's 1e-8 rather than burn's 1e-5 default).
    pub adam_eps: f64,
    /// Lion β₁, β₂ (the Lion paper's 0.9, 0.99).
    pub lion_betas: [f64; 2],
    /// Minibatch size (§4.1: 128).
    pub batch_size: usize,
    /// Discount γ (§4.1: 0.9).
    pub gamma: f64,
    /// Polyak factor τ of the target critics (§4.1: 0.05).
    pub tau: f64,
    /// Initial temperature α₀.
    pub alpha_init: f64,
    /// Learn log α towards `target_entropy`; if false α stays at `alpha_init`.
    pub learn_alpha: bool,
    /// Entropy target H̄ of the temperature loss (prototype: −8 for 4 actions).
    pub target_entropy: f64,
    /// Hidden widths of the `Mlp` actor.
    pub actor_hidden: Vec<usize>,
    /// Width of the gated layer and of the mixing layer of the `Concerto` actor.
    pub concerto_hidden: usize,
    /// Hidden widths of each of the twin Q critics.
    pub critic_hidden: Vec<usize>,
    /// Replay ring capacity in transitions.
    pub replay_capacity: usize,
    /// No update before this many transitions are stored.
    pub learning_starts: usize,
    /// Update-to-data ratio: gradient steps owed per pushed transition (may be fractional).
    pub updates_per_transition: f64,
    /// Factor applied to the reward given to `push` before it is stored (eq. 98's λ).
    pub reward_scale: f64,
    /// Added to the stored (already scaled) reward of a terminal transition (|E| > 90°, §3.5).
    pub terminal_penalty: f64,
    /// Lower bound of the actor's log σ.
    pub log_std_min: f64,
    /// Upper bound of the actor's log σ.
    pub log_std_max: f64,
    /// Actor network kind.
    pub actor: ActorKind,
    /// Seed of every random stream (weight init, replay sampling, policy noise).
    pub seed: u64,
}

impl Default for SacConfig {
    /// What works per `shared/rl-prototype.md`: Adam 3e-4 / 1e-3 / 1e-3, α₀ 0.1, H̄ −8,
    /// reward × 10, γ 0.9, τ 0.05, batch 128, updates from 256 transitions on, one update per
    /// transition, terminal penalty −(π/2)/(1−γ)·10; the §3.6 Concerto actor (H = 32), which
    /// beat the prototype's MLP [64, 64] in every condition (docs/actor.md, docs/results.md).
    fn default() -> Self {
        let gamma = 0.9;
        let reward_scale = 10.0;
        Self {
            optimizer: OptimizerKind::Adam,
            lr_actor: 3e-4,
            lr_critic: 1e-3,
            lr_alpha: 1e-3,
            adam_betas: [0.9, 0.999],
            adam_eps: 1e-8,
            lion_betas: [0.9, 0.99],
            batch_size: 128,
            gamma,
            tau: 0.05,
            alpha_init: 0.1,
            learn_alpha: true,
            target_entropy: -8.0,
            actor_hidden: vec![64, 64],
            concerto_hidden: 32,
            critic_hidden: vec![64, 64],
            replay_capacity: 1_000_000,
            learning_starts: 256,
            updates_per_transition: 1.0,
            reward_scale,
            terminal_penalty: -std::f64::consts::FRAC_PI_2 / (1.0 - gamma) * reward_scale,
            log_std_min: -5.0,
            log_std_max: 2.0,
            actor: ActorKind::Concerto,
            seed: 0,
        }
    }
}

impl SacConfig {
    /// ConcertoRL §4.1 exactly: Lion, lr 0.015 (actor) / 0.0015 (critic), batch 128, γ 0.9,
    /// τ 0.05, and (like the default) the §3.6 Concerto actor. The paper gives no temperature learning rate, so
    /// log α uses the critic's 0.0015. Everything the paper does not name is `default()`.
    /// (The prototype found these Lion rates diverge on this plant; see rl-prototype.md.)
    pub fn paper() -> Self {
        Self {
            optimizer: OptimizerKind::Lion,
            lr_actor: 0.015,
            lr_critic: 0.0015,
            lr_alpha: 0.0015,
            batch_size: 128,
            gamma: 0.9,
            tau: 0.05,
            ..Self::default()
        }
    }

    /// Checks ranges; called by `Sac::new`.
    pub fn validate(&self) -> Result<(), SacError> {
        let bad = |m: &str| Err(SacError::Config(m.to_string()));
        let finite = [
            self.lr_actor,
            self.lr_critic,
            self.lr_alpha,
            self.gamma,
            self.tau,
            self.alpha_init,
            self.target_entropy,
            self.updates_per_transition,
            self.reward_scale,
            self.terminal_penalty,
            self.log_std_min,
            self.log_std_max,
            self.adam_eps,
        ];
        if finite.iter().any(|x| !x.is_finite()) {
            return bad("all numeric hyper-parameters must be finite");
        }
        // Bounds beyond which training can only diverge (a checkpoint of non-finite weights is
        // refused at restore): the presets sit far inside them.
        let lr = [self.lr_actor, self.lr_critic, self.lr_alpha];
        if lr.iter().any(|l| !(0.0..=1.0).contains(l)) {
            return bad("learning rates lr_actor, lr_critic, lr_alpha must be in [0, 1]");
        }
        if !(self.reward_scale > 0.0 && self.reward_scale <= 1e4) {
            return bad("reward_scale must be in (0, 10000]");
        }
        if self.terminal_penalty.abs() > 1e8 {
            return bad("terminal_penalty must be within ±1e8");
        }
        if self.alpha_init > 1e3 {
            return bad("alpha_init must be <= 1000");
        }
        if self.target_entropy.abs() > 1e3 {
            return bad("target_entropy must be within ±1000");
        }
        if self.log_std_min < -50.0 || self.log_std_max > 10.0 {
            return bad("log_std_min must be >= -50 and log_std_max <= 10");
        }
        if !(self.adam_eps > 0.0 && self.adam_eps <= 1.0) {
            return bad("adam_eps must be in (0, 1]");
        }
        let betas = [self.adam_betas, self.lion_betas];
        if betas.iter().flatten().any(|b| !(0.0..1.0).contains(b)) {
            return bad("adam_betas and lion_betas must be in [0, 1)");
        }
        if self.updates_per_transition > 1e3 {
            return bad("updates_per_transition must be <= 1000");
        }
        if self.batch_size == 0 {
            return bad("batch_size must be >= 1");
        }
        if !(0.0..1.0).contains(&self.gamma) {
            return bad("gamma must be in [0, 1)");
        }
        if !(0.0..=1.0).contains(&self.tau) {
            return bad("tau must be in [0, 1]");
        }
        if self.alpha_init <= 0.0 {
            return bad("alpha_init must be > 0");
        }
        if self.log_std_min >= self.log_std_max {
            return bad("log_std_min must be < log_std_max");
        }
        if self.replay_capacity < self.batch_size {
            return bad("replay_capacity must be >= batch_size");
        }
        if self.updates_per_transition < 0.0 {
            return bad("updates_per_transition must be >= 0");
        }
        if self.actor_hidden.is_empty() || self.actor_hidden.contains(&0) {
            return bad("actor_hidden must be non-empty with widths >= 1");
        }
        if self.critic_hidden.is_empty() || self.critic_hidden.contains(&0) {
            return bad("critic_hidden must be non-empty with widths >= 1");
        }
        if self.concerto_hidden == 0 {
            return bad("concerto_hidden must be >= 1");
        }
        Ok(())
    }

    /// The actor architecture this config builds for `layout` and `act_dim`.
    pub fn actor_spec(&self, layout: ObsLayout, act_dim: usize) -> crate::ActorSpec {
        crate::ActorSpec {
            layout,
            act_dim,
            kind: self.actor,
            mlp_hidden: self.actor_hidden.clone(),
            concerto_hidden: self.concerto_hidden,
            log_std_min: self.log_std_min as f32,
            log_std_max: self.log_std_max as f32,
        }
    }
}

/// Named presets: `"default"` → [`SacConfig::default`], `"paper"` → [`SacConfig::paper`].
pub fn preset(name: &str) -> Result<SacConfig, SacError> {
    match name {
        "default" => Ok(SacConfig::default()),
        "paper" => Ok(SacConfig::paper()),
        other => Err(SacError::UnknownPreset(other.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_toml_keeps_defaults() {
        let cfg: SacConfig = toml::from_str("lr_actor = 0.001\noptimizer = \"lion\"\n").unwrap();
        assert_eq!(cfg.lr_actor, 0.001);
        assert_eq!(cfg.optimizer, OptimizerKind::Lion);
        assert_eq!(cfg.batch_size, 128);
        assert_eq!(cfg.critic_hidden, vec![64, 64]);
        let empty: SacConfig = toml::from_str("").unwrap();
        assert_eq!(empty, SacConfig::default());
        assert!(toml::from_str::<SacConfig>("no_such_key = 1").is_err());
    }

    #[test]
    fn toml_round_trip_and_presets() {
        for name in ["default", "paper"] {
            let cfg = preset(name).unwrap();
            cfg.validate().unwrap();
            let s = toml::to_string(&cfg).unwrap();
            assert_eq!(toml::from_str::<SacConfig>(&s).unwrap(), cfg);
        }
        assert!(matches!(preset("x"), Err(SacError::UnknownPreset(_))));
        let p = SacConfig::paper();
        assert_eq!(
            (p.lr_actor, p.lr_critic, p.batch_size),
            (0.015, 0.0015, 128)
        );
        assert_eq!(
            (p.gamma, p.tau, p.optimizer),
            (0.9, 0.05, OptimizerKind::Lion)
        );
        let d = SacConfig::default();
        assert!((d.terminal_penalty + 157.079_632_679).abs() < 1e-6);
    }
}
