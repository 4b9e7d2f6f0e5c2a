//! The `concerto.v1` gRPC protocol: tonic/prost code generated from `proto/concerto/v1/*.proto`
//! (compiled by protox, so a build needs no protoc) and the conversions between its messages and the
//! core's types. The only crate (besides the service code) that knows protobuf.

#[allow(clippy::all, clippy::pedantic)]
pub mod v1 {
    tonic::include_proto!("concerto.v1");
}

/// The encoded `FileDescriptorSet` of the protocol (for server reflection).
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/concerto_descriptor.bin"));

use concerto_learner::FlatBatch;
use concerto_rollout::Transition;

/// Flatten one worker's transitions into a batch message (rows in order).
pub fn batch_from_transitions(
    experiment_id: &str,
    worker_id: u32,
    sequence: u64,
    policy_version: u64,
    transitions: &[Transition],
    avg_reward: f64,
    env_steps: u64,
) -> v1::TransitionBatch {
    let obs_dim = transitions.first().map_or(0, |t| t.obs.len());
    let n = transitions.len();
    let mut b = v1::TransitionBatch {
        experiment_id: experiment_id.to_string(),
        worker_id,
        sequence,
        policy_version,
        count: n as u32,
        obs: Vec::with_capacity(n * obs_dim),
        action: Vec::with_capacity(n * 4),
        reward: Vec::with_capacity(n),
        next_obs: Vec::with_capacity(n * obs_dim),
        done: Vec::with_capacity(n),
        avg_reward,
        env_steps,
    };
    for t in transitions {
        b.obs.extend_from_slice(&t.obs);
        b.action.extend_from_slice(&t.action);
        b.reward.push(t.reward);
        b.next_obs.extend_from_slice(&t.next_obs);
        b.done.push(t.done);
    }
    b
}

/// Borrow a batch message as the learner's flat batch (no copy). Shapes are checked by
/// [`FlatBatch::validate`] / `Learner::ingest_flat`, not here.
pub fn as_flat(b: &v1::TransitionBatch) -> FlatBatch<'_> {
    FlatBatch {
        count: b.count as usize,
        obs: &b.obs,
        action: &b.action,
        reward: &b.reward,
        next_obs: &b.next_obs,
        done: &b.done,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn batch_round_trips_through_protobuf() {
        let t = Transition {
            obs: vec![1.0, 2.0],
            action: vec![0.1, 0.2, 0.3, 0.4],
            reward: -0.5,
            next_obs: vec![3.0, 4.0],
            done: true,
            policy_version: 7,
        };
        let b = batch_from_transitions("e", 3, 9, 7, &[t.clone(), t], 0.25, 100);
        let bytes = b.encode_to_vec();
        let d = v1::TransitionBatch::decode(bytes.as_slice()).unwrap();
        assert_eq!(d, b);
        let f = as_flat(&d);
        assert_eq!(f.count, 2);
        assert!(f.validate(2, 4).is_ok());
        assert_eq!(f.obs, &[1.0, 2.0, 1.0, 2.0]);
    }
}
