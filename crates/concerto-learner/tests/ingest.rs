//! The learner validates a whole batch before storing any of it, and publishes through one step.

use concerto_learner::{Learner, LearnerConfig};
use concerto_rollout::{RolloutConfig, Transition};
use concerto_sac::SacConfig;

fn transition(dim: usize, reward: f32) -> Transition {
    Transition {
        obs: vec![0.1; dim],
        action: vec![0.0; 4],
        reward,
        next_obs: vec![0.2; dim],
        done: false,
        policy_version: 1,
    }
}

fn learner() -> (Learner, usize) {
    let layout = RolloutConfig::default().layout();
    let l = Learner::new(LearnerConfig::default(), &SacConfig::default(), layout).unwrap();
    (l, layout.obs_dim())
}

#[test]
fn a_bad_transition_rejects_the_whole_batch() {
    let (mut l, dim) = learner();
    let mut batch = vec![transition(dim, -0.1), transition(dim, -0.2)];
    batch.push(transition(dim, f32::NAN));
    assert!(l.ingest(&batch).is_err());
    let mut short = transition(dim, -0.1);
    short.obs.pop();
    assert!(l.ingest(&[transition(dim, -0.1), short]).is_err());
    let mut wild = transition(dim, -0.1);
    wild.action[2] = 1.5;
    assert!(l.ingest(&[wild]).is_err());
    assert_eq!(l.accepted(), 0);
    assert_eq!(
        l.sac().replay().len(),
        0,
        "nothing stored from rejected batches"
    );
    assert_eq!(l.ingest(&[transition(dim, -0.1)]).unwrap(), 1);
    assert_eq!(l.sac().replay().len(), 1);
}

#[test]
fn first_publication_is_the_initial_actor_and_versions_grow() {
    let (mut l, dim) = learner();
    let p = l.maybe_publish().unwrap().expect("initial policy");
    assert_eq!(p.lineage.version, 1);
    assert_eq!(p.lineage.branch, "init");
    assert_eq!(p.weights, l.sac().actor_weights());
    assert!(
        l.maybe_publish().unwrap().is_none(),
        "nothing new to publish yet"
    );
    let mut last = 1;
    for i in 0..3000 {
        l.ingest(&[transition(dim, -0.01 * (i % 7) as f32)])
            .unwrap();
        l.train().unwrap();
        if let Some(p) = l.maybe_publish().unwrap() {
            assert!(p.lineage.version > last);
            assert_eq!(p.lineage.parents, vec![last]);
            last = p.lineage.version;
        }
    }
    assert!(last > 2, "periodic and composer publications happened");
}

fn learner_of(cfg: SacConfig) -> Learner {
    let layout = RolloutConfig::default().layout();
    Learner::new(LearnerConfig::default(), &cfg, layout).unwrap()
}

/// `train_together` over learners of two shapes (grouped by shape, at most GROUP_LIMIT per group)
/// leaves each exactly where its own `train` would.
#[test]
fn training_together_equals_training_alone() {
    let configs = || {
        let small = |seed, actor| SacConfig {
            seed,
            actor,
            batch_size: 16,
            learning_starts: 32,
            replay_capacity: 1000,
            ..SacConfig::default()
        };
        use concerto_sac::ActorKind::{Concerto, Mlp};
        vec![
            small(1, Mlp),
            small(2, Concerto),
            small(3, Mlp),
            small(4, Mlp),
        ]
    };
    let mut alone: Vec<Learner> = configs().into_iter().map(learner_of).collect();
    let mut together: Vec<Learner> = configs().into_iter().map(learner_of).collect();
    let dim = RolloutConfig::default().layout().obs_dim();
    for i in 0..60 {
        let t = [transition(dim, -0.01 * (i % 5) as f32)];
        for l in alone.iter_mut() {
            l.ingest(&t).unwrap();
            l.train().unwrap();
        }
        for l in together.iter_mut() {
            l.ingest(&t).unwrap();
        }
        let mut refs: Vec<&mut Learner> = together.iter_mut().collect();
        Learner::train_together(&mut refs).unwrap();
    }
    for (a, t) in alone.iter().zip(&together) {
        assert!(a.sac().num_updates() > 0);
        assert_eq!(a.sac().state_bytes(), t.sac().state_bytes());
        assert_eq!(a.last_stats(), t.last_stats());
    }
}
