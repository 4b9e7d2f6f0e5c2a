//! Crate-level unit tests (agent, actors, and the plain-f32 `Policy` of concerto-policy against
//! the burn actor). Module-local tests live next to their code.
#![allow(clippy::needless_range_loop)]

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use crate::actor::{Actor, HALF_LN_2PI, Noise};
use crate::*;

fn dev() -> Device {
    Device::flex()
}

fn t2(v: Vec<f32>, r: usize, c: usize) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v, [r, c]), &dev())
}

fn vec_of<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec::<f32>().unwrap()
}

fn small_cfg(kind: ActorKind) -> SacConfig {
    SacConfig {
        actor: kind,
        batch_size: 32,
        learning_starts: 64,
        replay_capacity: 1000,
        seed: 7,
        ..SacConfig::default()
    }
}

fn random_obs(rng: &mut StdRng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

fn fill(sac: &mut Sac, n: usize, seed: u64) {
    let mut rng = StdRng::seed_from_u64(seed);
    let od = sac.actor_spec().layout.obs_dim();
    let ad = sac.actor_spec().act_dim;
    for k in 0..n {
        let o = random_obs(&mut rng, od);
        let a = random_obs(&mut rng, ad);
        let o2 = random_obs(&mut rng, od);
        sac.push(&o, &a, -rng.random::<f32>(), &o2, k % 50 == 49)
            .unwrap();
    }
}

#[test]
fn parameter_counts_match_docs() {
    let layout = ObsLayout::new(4, 4);
    let mlp = SacConfig {
        actor: ActorKind::Mlp,
        ..SacConfig::default()
    }
    .actor_spec(layout, 4);
    // The default actor is the Concerto network.
    let con = SacConfig::default().actor_spec(layout, 4);
    // docs/actor.md: obs 48 → 64 → 64 → 8 ; features 60 → 64 (gate|value 32+32), 32 → 32, 32 → 8.
    assert_eq!(mlp.num_params(), 48 * 64 + 64 + 64 * 64 + 64 + 64 * 8 + 8);
    assert_eq!(mlp.num_params(), 7816);
    assert_eq!(layout.feature_dim(), 60);
    assert_eq!(con.num_params(), 60 * 64 + 64 + 32 * 32 + 32 + 32 * 8 + 8);
    assert_eq!(con.num_params(), 5224);
    for spec in [&mlp, &con] {
        let w = spec.init_weights(&mut StdRng::seed_from_u64(0));
        let actor = Actor::from_flat(spec, &w, &dev());
        assert_eq!(actor.num_params(), spec.num_params());
    }
    // n = m = 2 (the prototype's smallest setting).
    let l2 = ObsLayout::new(2, 2);
    assert_eq!(
        SacConfig {
            actor: ActorKind::Mlp,
            ..SacConfig::default()
        }
        .actor_spec(l2, 4)
        .num_params(),
        24 * 64 + 64 + 4160 + 520
    );
    assert_eq!(
        SacConfig::default().actor_spec(l2, 4).num_params(),
        28 * 64 + 64 + 1056 + 264
    );
}

#[test]
fn log_prob_matches_numeric_change_of_variables() {
    let layout = ObsLayout::new(2, 2);
    for kind in [ActorKind::Mlp, ActorKind::Concerto] {
        let spec = SacConfig {
            actor: kind,
            ..SacConfig::default()
        }
        .actor_spec(layout, 4);
        let actor = Actor::from_flat(
            &spec,
            &spec.init_weights(&mut StdRng::seed_from_u64(3)),
            &dev(),
        );
        let mut rng = StdRng::seed_from_u64(11);
        let b = 16;
        let obs = random_obs(&mut rng, b * layout.obs_dim());
        let eps: Vec<f32> = (0..b * 4).map(|_| rng.sample(StandardNormal)).collect();
        let noise = Noise::new(eps.clone(), b, 4, &dev());
        let (a, logp) = actor.sample(t2(obs.clone(), b, layout.obs_dim()), noise);
        let (mean, log_std) = actor.gaussian(t2(obs, b, layout.obs_dim()));
        let (a, logp, mean, log_std) = (vec_of(a), vec_of(logp), vec_of(mean), vec_of(log_std));
        for r in 0..b {
            let mut lp = 0.0f64;
            for k in 0..4 {
                let i = r * 4 + k;
                let (m, s) = (mean[i] as f64, (log_std[i] as f64).exp());
                let u = m + s * eps[i] as f64;
                assert!((u.tanh() - a[i] as f64).abs() < 1e-5);
                let log_n =
                    -0.5 * ((u - m) / s).powi(2) - s.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
                let h = 1e-4;
                let dadu = ((u + h).tanh() - (u - h).tanh()) / (2.0 * h);
                lp += log_n - (dadu + 1e-6).ln();
            }
            assert!(
                (lp - logp[r] as f64).abs() < 2e-3,
                "row {r}: {lp} vs {}",
                logp[r]
            );
        }
    }
    // The squashed density integrates to one (1-D, μ = 0.3, log σ = −0.5).
    let (m, s) = (0.3f64, (-0.5f64).exp());
    let n = 200_000;
    let mut total = 0.0;
    for j in 0..n {
        let a = -1.0 + (j as f64 + 0.5) * 2.0 / n as f64;
        let u = a.atanh();
        let eps = (u - m) / s;
        let lp = -0.5 * eps * eps - s.ln() - HALF_LN_2PI as f64 - (1.0 - a * a + 1e-6).ln();
        total += lp.exp() * 2.0 / n as f64;
    }
    assert!((total - 1.0).abs() < 1e-3, "density integrates to {total}");
}

#[test]
fn policy_matches_burn_actor() {
    let layout = ObsLayout::new(3, 4);
    for kind in [ActorKind::Mlp, ActorKind::Concerto] {
        let cfg = small_cfg(kind);
        let mut sac = Sac::new(&cfg, layout, 4).unwrap();
        fill(&mut sac, 100, 1);
        for _ in 0..5 {
            sac.update().unwrap();
        }
        let policy = Policy::from_weights(sac.actor_spec(), &sac.actor_weights()).unwrap();
        let mut rng = StdRng::seed_from_u64(2);
        for _ in 0..20 {
            let obs = random_obs(&mut rng, layout.obs_dim());
            let spec = sac.actor_spec().clone();
            let actor = Actor::from_flat(&spec, &sac.actor_weights(), &dev());
            let burn_a = vec_of(actor.mean_action(t2(obs.clone(), 1, layout.obs_dim())));
            let host_a = policy.act(&obs, None::<&mut StdRng>);
            assert_eq!(sac.try_act(&obs, true).unwrap(), host_a.to_vec());
            for k in 0..4 {
                assert!(
                    (burn_a[k] - host_a[k]).abs() < 1e-5,
                    "{kind:?} {burn_a:?} {host_a:?}"
                );
            }
            // Stochastic: same ε stream on both sides.
            let seed = rng.random::<u64>();
            let host_s = policy.act(&obs, Some(&mut StdRng::seed_from_u64(seed)));
            let mut er = StdRng::seed_from_u64(seed);
            let eps: Vec<f32> = (0..4).map(|_| er.sample(StandardNormal)).collect();
            let (a, _) = actor.sample(
                t2(obs.clone(), 1, layout.obs_dim()),
                Noise::new(eps, 1, 4, &dev()),
            );
            let a = vec_of(a);
            for k in 0..4 {
                assert!((a[k] - host_s[k]).abs() < 1e-5, "{kind:?} {a:?} {host_s:?}");
            }
        }
        // Invalid input → zero action, typed error from act_into.
        assert_eq!(policy.act(&[0.0; 3], None::<&mut StdRng>), [0.0; 4]);
        let mut out = [0.0; 4];
        assert!(
            policy
                .act_into(&[0.0; 3], None::<&mut StdRng>, &mut out)
                .is_err()
        );
    }
}

#[test]
fn actor_weights_round_trip() {
    let layout = ObsLayout::new(2, 3);
    for kind in [ActorKind::Mlp, ActorKind::Concerto] {
        let mut sac = Sac::new(&small_cfg(kind), layout, 4).unwrap();
        let w = sac.actor_weights();
        assert_eq!(w.len(), sac.actor_spec().num_params());
        let w2: Vec<f32> = w
            .iter()
            .enumerate()
            .map(|(i, x)| x * 0.5 + (i % 7) as f32 * 1e-3)
            .collect();
        sac.set_actor_weights(&w2).unwrap();
        assert_eq!(sac.actor_weights(), w2);
        assert!(matches!(
            sac.set_actor_weights(&w2[1..]),
            Err(SacError::Length {
                what: "weights",
                ..
            })
        ));
        let mut bad = w2.clone();
        bad[3] = f32::NAN;
        assert!(sac.set_actor_weights(&bad).is_err());
        assert_eq!(sac.actor_weights(), w2);
        // Training still works after replacement (optimiser state follows the ids).
        fill(&mut sac, 80, 4);
        sac.update().unwrap();
        assert_ne!(sac.actor_weights(), w2);
    }
}

#[test]
fn polyak_moves_targets_by_tau() {
    let mut cfg = small_cfg(ActorKind::Mlp);
    cfg.tau = 0.05;
    let mut sac = Sac::new(&cfg, ObsLayout::new(2, 2), 4).unwrap();
    let theta0 = sac.critic_weights();
    assert_eq!(sac.target_weights(), theta0, "targets start as copies");
    fill(&mut sac, 100, 9);
    sac.update().unwrap();
    let theta1 = sac.critic_weights();
    let target1 = sac.target_weights();
    assert_ne!(theta1, theta0);
    for i in 0..theta0.len() {
        let want = 0.95 * theta0[i] + 0.05 * theta1[i];
        assert!(
            (target1[i] - want).abs() < 1e-6,
            "{i}: {} vs {want}",
            target1[i]
        );
    }
}

#[test]
fn same_seed_same_weights() {
    for kind in [ActorKind::Mlp, ActorKind::Concerto] {
        let run = || {
            let mut sac = Sac::new(&small_cfg(kind), ObsLayout::new(2, 2), 4).unwrap();
            fill(&mut sac, 200, 5);
            let mut s = Vec::new();
            for _ in 0..50 {
                s.push(sac.update().unwrap());
            }
            (
                sac.actor_weights(),
                sac.critic_weights(),
                s,
                sac.act(&[0.1; 24], false),
            )
        };
        let (a, b) = (run(), run());
        assert_eq!(a, b);
        let other = Sac::new(
            &SacConfig {
                seed: 8,
                ..small_cfg(kind)
            },
            ObsLayout::new(2, 2),
            4,
        )
        .unwrap();
        assert_ne!(other.actor_weights(), a.0);
    }
}

#[test]
fn checkpoint_resumes_bit_exactly() {
    let cfg = small_cfg(ActorKind::Concerto);
    let layout = ObsLayout::new(2, 2);
    let mut a = Sac::new(&cfg, layout, 4).unwrap();
    fill(&mut a, 150, 3);
    for _ in 0..20 {
        a.update().unwrap();
    }
    let state = a.state_bytes();
    let replay = a.export_replay();
    let mut b = Sac::new(&cfg, layout, 4).unwrap();
    b.load_state_bytes(&state).unwrap();
    b.import_replay(&replay).unwrap();
    assert_eq!(b.actor_weights(), a.actor_weights());
    assert_eq!(b.num_updates(), 20);
    for _ in 0..10 {
        assert_eq!(a.update().unwrap(), b.update().unwrap());
    }
    assert_eq!(a.actor_weights(), b.actor_weights());
    assert_eq!(a.target_weights(), b.target_weights());
    // Corrupt / foreign checkpoints are refused and leave the agent untouched.
    let before = b.actor_weights();
    assert!(b.load_state_bytes(&state[..state.len() / 2]).is_err());
    assert!(b.load_state_bytes(b"garbage").is_err());
    let mut other = Sac::new(&cfg, ObsLayout::new(3, 2), 4).unwrap();
    assert!(other.load_state_bytes(&state).is_err());
    assert_eq!(b.actor_weights(), before);
}

#[test]
fn push_validates() {
    let mut sac = Sac::new(&small_cfg(ActorKind::Mlp), ObsLayout::new(2, 2), 4).unwrap();
    let o = [0.0; 24];
    assert!(sac.push(&o, &[0.0; 3], 0.0, &o, false).is_err());
    assert!(sac.push(&o, &[0.0; 4], f32::NAN, &o, false).is_err());
    assert!(sac.push(&o[..23], &[0.0; 4], 0.0, &o, false).is_err());
    assert_eq!(sac.replay().len(), 0);
    assert!(matches!(sac.update(), Err(SacError::NotReady { .. })));
    assert!(!sac.ready());
    fill(&mut sac, 64, 0);
    assert!(sac.ready());
    assert_eq!(sac.updates_due(), 1);
    assert!(sac.maybe_update().unwrap().is_some());
    assert_eq!(sac.updates_due(), 0);
    assert!(Sac::new(&small_cfg(ActorKind::Concerto), ObsLayout::new(2, 2), 3).is_err());
    assert_eq!(sac.act(&[0.0; 5], true), vec![0.0; 4]);
}

/// 1-D bandit: reward −(a − 0.5)², every step terminal. The deterministic action must move
/// from ≈ 0 to ≈ 0.5 within a few hundred updates.
#[test]
fn learns_a_bandit() {
    let layout = ObsLayout {
        n_ref: 1,
        m_hist: 1,
        wings: 1,
        angle_filter_slots: None,
    };
    let cfg = SacConfig {
        batch_size: 64,
        learning_starts: 128,
        replay_capacity: 10_000,
        lr_actor: 3e-3,
        lr_critic: 3e-3,
        target_entropy: -1.0,
        terminal_penalty: 0.0,
        actor_hidden: vec![32, 32],
        critic_hidden: vec![32, 32],
        seed: 1,
        ..SacConfig::default()
    };
    let mut sac = Sac::new(&cfg, layout, 1).unwrap();
    let mut rng = StdRng::seed_from_u64(0);
    let obs =
        |rng: &mut StdRng| -> Vec<f32> { (0..3).map(|_| rng.random_range(-1.0..1.0)).collect() };
    let start = sac.act(&[0.0; 3], true)[0];
    for step in 0..600 {
        let o = obs(&mut rng);
        let a = if step < 128 {
            vec![rng.random_range(-1.0..1.0)]
        } else {
            sac.act(&o, false)
        };
        let r = -(a[0] - 0.5).powi(2);
        sac.push(&o, &a, r, &obs(&mut rng), true).unwrap();
        sac.maybe_update().unwrap();
    }
    let mut mean = 0.0;
    for _ in 0..20 {
        mean += sac.act(&obs(&mut rng), true)[0] / 20.0;
    }
    assert!(
        (mean - 0.5).abs() < 0.15,
        "start {start}, learnt mean action {mean}"
    );
}

#[test]
fn divergence_is_reported_before_the_step() {
    let mut sac = Sac::new(&small_cfg(ActorKind::Mlp), ObsLayout::new(2, 2), 4).unwrap();
    let huge = [3e38f32; 24];
    for _ in 0..64 {
        sac.push(&huge, &[0.0; 4], -1.0, &huge, false).unwrap();
    }
    let (a, c) = (sac.actor_weights(), sac.critic_weights());
    assert!(matches!(sac.update(), Err(SacError::Diverged(_))));
    assert_eq!((sac.actor_weights(), sac.critic_weights()), (a, c));
    assert_eq!(sac.num_updates(), 0);
}

#[test]
fn a_diverged_update_is_skipped_and_training_goes_on() {
    let mut sac = Sac::new(&small_cfg(ActorKind::Mlp), ObsLayout::new(2, 2), 4).unwrap();
    let huge = [3e38f32; 24];
    for _ in 0..64 {
        sac.push(&huge, &[0.0; 4], -1.0, &huge, false).unwrap();
    }
    let due = sac.updates_due();
    assert!(due > 0);
    let (a, c) = (sac.actor_weights(), sac.critic_weights());
    assert_eq!(sac.maybe_update().unwrap(), None);
    assert_eq!(sac.num_skipped(), due as u64);
    assert_eq!(sac.num_updates(), 0);
    assert_eq!(sac.updates_due(), 0, "a skipped update consumes its credit");
    assert_eq!((sac.actor_weights(), sac.critic_weights()), (a, c));
    // The skip count survives a checkpoint round trip.
    let bytes = sac.state_bytes();
    let mut other = Sac::new(&small_cfg(ActorKind::Mlp), ObsLayout::new(2, 2), 4).unwrap();
    other.load_state_bytes(&bytes).unwrap();
    assert_eq!(other.num_skipped(), due as u64);
}
