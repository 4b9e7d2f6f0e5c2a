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
    let l = Learner::new(
        LearnerConfig::default(),
        &SacConfig::default(),
        layout,
        &concerto_sac::cpu_device(),
    )
    .unwrap();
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
