//! The written-out update (`pass/`, `update.rs`) against burn's autodiff on the same modules, and
//! a group update against the solo updates of its members.
#![allow(clippy::needless_range_loop)]

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;

use crate::actor::{Actor, Noise};
use crate::critic::{TwinCritic, init_critic};
use crate::flat::{grads_flat, load_flat, to_flat};
use crate::pass::stack::{CriticShape, stack_actor};
use crate::update::{Dims, actor_gradients, critic_gradients, twin_input};
use crate::*;

fn t2(v: Vec<f32>, r: usize, c: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(v, [r, c]), device)
}

fn uniform(rng: &mut StdRng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0..1.0)).collect()
}

fn close(what: &str, ours: &[f32], reference: &[f32]) {
    assert_eq!(ours.len(), reference.len(), "{what}: lengths");
    let scale = reference
        .iter()
        .fold(0.0f32, |m, x| m.max(x.abs()))
        .max(1e-6);
    for (i, (a, b)) in ours.iter().zip(reference).enumerate() {
        assert!(
            (a - b).abs() <= 1e-4 * scale,
            "{what}[{i}]: written-out {a}, autodiff {b} (scale {scale})"
        );
    }
}

#[test]
fn init_critic_is_the_modules_initialisation() {
    let device = Device::flex();
    let m = TwinCritic::new(10, &[16, 8], &mut StdRng::seed_from_u64(4), &device);
    let flat = init_critic(10, &[16, 8], &mut StdRng::seed_from_u64(4));
    assert_eq!(to_flat(&m).unwrap(), flat);
    assert_eq!(CriticShape::new(10, &[16, 8]).num_params(), flat.len());
}

/// Critic and actor gradients of two experiments stacked, each against autodiff on its own.
#[test]
fn written_out_gradients_match_autodiff() {
    let layout = ObsLayout::new(2, 3);
    let (od, ad, b) = (layout.obs_dim(), 4, 24);
    let plain = Device::flex();
    let ad_dev = plain.clone().autodiff();
    for kind in [ActorKind::Mlp, ActorKind::Concerto] {
        let cfg = SacConfig {
            actor: kind,
            critic_hidden: vec![16, 12],
            ..SacConfig::default()
        };
        let spec = cfg.actor_spec(layout, ad);
        let shape = CriticShape::new(od + ad, &cfg.critic_hidden);
        let mut rng = StdRng::seed_from_u64(9);
        let critics: Vec<Vec<f32>> = (0..2)
            .map(|_| init_critic(od + ad, &cfg.critic_hidden, &mut rng))
            .collect();
        let actors: Vec<Vec<f32>> = (0..2).map(|_| spec.init_weights(&mut rng)).collect();
        let obs = uniform(&mut rng, 2 * b * od);
        let act = uniform(&mut rng, 2 * b * ad);
        let y: Vec<Vec<f32>> = (0..2).map(|_| uniform(&mut rng, b)).collect();
        let eps: Vec<Vec<f32>> = (0..2)
            .map(|_| (0..b * ad).map(|_| rng.sample(StandardNormal)).collect())
            .collect();
        let alpha = [0.2f32, 0.05];
        let dims = Dims::whole(b, od, ad);

        let critic_w: Vec<&[f32]> = critics.iter().map(Vec::as_slice).collect();
        let stacked = shape.stack(&critic_w);
        let x = twin_input(&obs, &act, b, od, ad);
        let (loss, grads) = critic_gradients(&stacked, &shape, x, &y, &dims).unwrap();
        let actor_w: Vec<&[f32]> = actors.iter().map(Vec::as_slice).collect();
        let actor = stack_actor(&spec, &actor_w);
        let eps_refs: Vec<&[f32]> = eps.iter().map(Vec::as_slice).collect();
        let ap = actor_gradients(&spec, &actor, &stacked, &obs, &eps_refs, &alpha, &dims).unwrap();

        let template = TwinCritic::new(od + ad, &cfg.critic_hidden, &mut rng, &ad_dev);
        for k in 0..2 {
            let o = t2(obs[k * b * od..(k + 1) * b * od].to_vec(), b, od, &ad_dev);
            let a = t2(act[k * b * ad..(k + 1) * b * ad].to_vec(), b, ad, &ad_dev);
            let critic = load_flat(template.clone(), &critics[k]);
            let target = Tensor::<3>::from_data(TensorData::new(y[k].clone(), [1, b, 1]), &ad_dev);
            let l = (critic.forward(o.clone(), a) - target)
                .square()
                .mean()
                .mul_scalar(2.0);
            let l_v = l.clone().into_data().try_into_vec::<f32>().unwrap()[0];
            assert!(
                (l_v - loss[k]).abs() <= 1e-4 * l_v.abs(),
                "{kind:?} critic loss"
            );
            close(
                "critic grad",
                &grads[k],
                &grads_flat(&critic, &l.backward()).unwrap(),
            );

            let net = Actor::from_flat(&spec, &actors[k], &ad_dev);
            let (pi, logp) = net.sample(o.clone(), Noise::new(eps[k].clone(), b, ad, &ad_dev));
            let q = critic.valid().min_q(o, pi);
            let l = (logp.mul_scalar(alpha[k]) - q).mean();
            let l_v = l.clone().into_data().try_into_vec::<f32>().unwrap()[0];
            assert!(
                (l_v - ap.loss[k]).abs() <= 1e-4 * l_v.abs().max(1.0),
                "{kind:?} actor loss"
            );
            close(
                "actor grad",
                &ap.grads[k],
                &grads_flat(&net, &l.backward()).unwrap(),
            );
        }
    }
}

fn agent(kind: ActorKind, seed: u64, lr_actor: f64) -> Sac {
    let cfg = SacConfig {
        actor: kind,
        batch_size: 32,
        learning_starts: 64,
        replay_capacity: 1000,
        lr_actor,
        seed,
        ..SacConfig::default()
    };
    let mut sac = Sac::new(&cfg, ObsLayout::new(2, 2), 4).unwrap();
    let mut rng = StdRng::seed_from_u64(seed + 100);
    for k in 0..150 {
        let o = uniform(&mut rng, 24);
        let a = uniform(&mut rng, 4);
        let o2 = uniform(&mut rng, 24);
        sac.push(&o, &a, -rng.random::<f32>(), &o2, k % 50 == 49)
            .unwrap();
    }
    sac
}

/// Three experiments (different seeds, replay and learning rates) updated as one group give
/// exactly, bit for bit, what each gives alone.
#[test]
fn group_update_equals_solo() {
    for kind in [ActorKind::Mlp, ActorKind::Concerto] {
        let make = || {
            [
                agent(kind, 1, 3e-4),
                agent(kind, 2, 1e-3),
                agent(kind, 3, 3e-4),
            ]
        };
        let mut solo = make();
        let mut group = make();
        for _ in 0..25 {
            let want: Vec<UpdateStats> = solo.iter_mut().map(|s| s.update().unwrap()).collect();
            let mut refs: Vec<&mut Sac> = group.iter_mut().collect();
            let got: Vec<UpdateStats> = Sac::update_group(&mut refs)
                .unwrap()
                .into_iter()
                .map(Result::unwrap)
                .collect();
            assert_eq!(got, want, "{kind:?}");
        }
        for (s, g) in solo.iter().zip(&group) {
            assert_eq!(s.state_bytes(), g.state_bytes(), "{kind:?}");
        }
    }
}

#[test]
fn group_of_other_shapes_is_refused_and_not_ready_agents_are_left_alone() {
    let mut a = agent(ActorKind::Mlp, 1, 3e-4);
    let mut b = agent(ActorKind::Concerto, 2, 3e-4);
    let before = b.state_bytes();
    let err = Sac::update_group(&mut [&mut a, &mut b]).unwrap_err();
    assert!(matches!(err, SacError::Config(_)), "{err}");
    assert_eq!(b.state_bytes(), before);
    let cfg = SacConfig {
        actor: ActorKind::Mlp,
        batch_size: 32,
        learning_starts: 64,
        replay_capacity: 1000,
        ..SacConfig::default()
    };
    let mut empty = Sac::new(&cfg, ObsLayout::new(2, 2), 4).unwrap();
    let out = Sac::update_group(&mut [&mut a, &mut empty]).unwrap();
    assert!(out[0].is_ok());
    assert!(matches!(out[1], Err(SacError::NotReady { .. })));
    assert_eq!(empty.num_updates(), 0);
}

/// On two threads (`set_threads(2)`) the critic half and the actor half of an update run at
/// once. The critics step exactly as on one thread (the same whole-minibatch passes: the same
/// bits); the actor is scored by the critics as they were before that step, so with a frozen
/// critic (learning rate 0) the whole update is the one-thread update, bit for bit, and with a
/// moving one only the actor differs. Two and three threads are each reproducible.
#[test]
fn two_threads_step_the_critics_as_one_and_score_the_actor_before_the_critic_step() {
    for kind in [ActorKind::Mlp, ActorKind::Concerto] {
        let on = |threads: usize, lr_critic: f64| {
            let mut s = agent(kind, 5, 3e-4);
            s.cfg.lr_critic = lr_critic;
            s.critic_opt.lr = lr_critic;
            s.set_threads(threads);
            s
        };
        let lr = SacConfig::default().lr_critic;
        let (mut two, mut one) = (on(2, lr), on(1, lr));
        let (got, want) = (two.update().unwrap(), one.update().unwrap());
        assert_eq!(
            got.critic_loss.to_bits(),
            want.critic_loss.to_bits(),
            "{kind:?}"
        );
        assert_eq!(two.critic_w, one.critic_w, "{kind:?}: the critic step");
        assert_ne!(
            two.actor_w, one.actor_w,
            "{kind:?}: the actor saw other critics"
        );

        let (mut two, mut one) = (on(2, 0.0), on(1, 0.0));
        for _ in 0..5 {
            two.update().unwrap();
            one.update().unwrap();
        }
        assert_eq!(
            two.state_bytes(),
            one.state_bytes(),
            "{kind:?}: frozen critics"
        );

        for threads in [2, 3] {
            let (mut a, mut b) = (on(threads, lr), on(threads, lr));
            for _ in 0..10 {
                a.update().unwrap();
                b.update().unwrap();
            }
            assert_eq!(a.state_bytes(), b.state_bytes(), "{kind:?} on {threads}");
            assert!(
                !a.same_shape(&one),
                "agents on another thread count never step together"
            );
        }
    }
}
