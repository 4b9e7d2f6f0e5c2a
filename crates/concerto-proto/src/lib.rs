//! The `concerto.v1` gRPC protocol: tonic/prost code generated from `proto/concerto/v1/*.proto`
//! (compiled by protox, so a build needs no protoc) and the conversions between its messages and the
//! core's types (concerto-policy's: no burn behind them). The only crate (besides the service code
//! and concerto-client) that knows protobuf.

pub mod codec;

#[allow(clippy::all, clippy::pedantic)]
pub mod v1 {
    tonic::include_proto!("concerto.v1");
}

/// Servers of `grpc.health.v1` and `grpc.reflection.v1`/`v1alpha` that decode with
/// [`codec::StrictCodec`]; their messages are tonic-health's and tonic-reflection's.
#[cfg(feature = "standard-servers")]
#[allow(clippy::all, clippy::pedantic)]
pub mod standard {
    pub mod health {
        tonic::include_proto!("grpc.health.v1");
    }
    pub mod reflection_v1 {
        tonic::include_proto!("grpc.reflection.v1");
    }
    pub mod reflection_v1alpha {
        tonic::include_proto!("grpc.reflection.v1alpha");
    }
}

/// The encoded `FileDescriptorSet` of the protocol (for server reflection).
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/concerto_descriptor.bin"));

use concerto_policy::{Batch, BenchProgress, FlatBatch};

/// `Some` only for a finite value: the protocol's "none" is an unset field, and a NaN (what
/// senders wrote before the field was `optional`) or an infinity means none too.
fn finite(v: Option<f64>) -> Option<f64> {
    v.filter(|x| x.is_finite())
}

/// One batch of a worker as a message (rows in order), numbered `sequence`.
pub fn batch_message(
    experiment_id: &str,
    worker_id: u32,
    sequence: u64,
    batch: &Batch,
) -> v1::TransitionBatch {
    let transitions = &batch.transitions;
    let obs_dim = transitions.first().map_or(0, |t| t.obs.len());
    let n = transitions.len();
    let mut b = v1::TransitionBatch {
        experiment_id: experiment_id.to_string(),
        worker_id,
        sequence,
        policy_version: batch.policy_version,
        // A batch is cut at a host-chosen size far below 2^32; saturate rather than wrap.
        count: u32::try_from(n).unwrap_or(u32::MAX),
        obs: Vec::with_capacity(n * obs_dim),
        action: Vec::with_capacity(n * 4),
        reward: Vec::with_capacity(n),
        next_obs: Vec::with_capacity(n * obs_dim),
        done: Vec::with_capacity(n),
        avg_reward: finite(batch.avg_reward),
        env_steps: batch.env_steps,
        progress: Some(progress_message(&batch.progress)),
        lease: 0,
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

/// A host's run metrics as a message (non-finite values as unset).
pub fn progress_message(p: &BenchProgress) -> v1::BenchProgress {
    v1::BenchProgress {
        best_avg_reward: finite(p.best_avg_reward),
        steps_to_target: p.steps_to_target,
        first500_mean_abs_error_deg: finite(p.first500_mean_abs_error_deg),
        last500_mean_abs_error_deg: finite(p.last500_mean_abs_error_deg),
        damage_events: p.damage_events,
        terminations: p.terminations,
    }
}

/// A batch's run metrics as the host sent them (`None`: it sent none); non-finite values read
/// as none.
pub fn progress(b: &v1::TransitionBatch) -> Option<BenchProgress> {
    b.progress.as_ref().map(|p| BenchProgress {
        best_avg_reward: finite(p.best_avg_reward),
        steps_to_target: p.steps_to_target,
        first500_mean_abs_error_deg: finite(p.first500_mean_abs_error_deg),
        last500_mean_abs_error_deg: finite(p.last500_mean_abs_error_deg),
        damage_events: p.damage_events,
        terminations: p.terminations,
    })
}

/// A batch's running average cost: `None` if unset, NaN or infinite.
pub fn avg_reward(b: &v1::TransitionBatch) -> Option<f64> {
    finite(b.avg_reward)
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
    use concerto_policy::Transition;
    use prost::Message;

    fn batch() -> Batch {
        let t = Transition {
            obs: vec![1.0, 2.0],
            action: vec![0.1, 0.2, 0.3, 0.4],
            reward: -0.5,
            next_obs: vec![3.0, 4.0],
            done: true,
            policy_version: 7,
        };
        Batch {
            transitions: vec![t.clone(), t],
            policy_version: 7,
            avg_reward: Some(0.25),
            env_steps: 100,
            progress: BenchProgress {
                best_avg_reward: Some(0.2),
                steps_to_target: None,
                first500_mean_abs_error_deg: Some(9.5),
                last500_mean_abs_error_deg: Some(1.5),
                damage_events: 2,
                terminations: 1,
            },
        }
    }

    #[test]
    fn batch_round_trips_through_protobuf() {
        let src = batch();
        let b = batch_message("e", 3, 9, &src);
        let bytes = b.encode_to_vec();
        let d = v1::TransitionBatch::decode(bytes.as_slice()).unwrap();
        assert_eq!(d, b);
        assert_eq!((d.sequence, d.policy_version, d.count), (9, 7, 2));
        assert_eq!(avg_reward(&d), Some(0.25));
        assert_eq!(progress(&d), Some(src.progress));
        let f = as_flat(&d);
        assert_eq!(f.count, 2);
        assert!(f.validate(2, 4).is_ok());
        assert_eq!(f.obs, &[1.0, 2.0, 1.0, 2.0]);
    }

    #[test]
    fn none_is_unset_and_nan_reads_as_none() {
        let mut src = batch();
        src.avg_reward = None;
        src.progress = BenchProgress::default();
        let b = batch_message("e", 3, 1, &src);
        let d = v1::TransitionBatch::decode(b.encode_to_vec().as_slice()).unwrap();
        assert_eq!(d.avg_reward, None);
        assert_eq!(avg_reward(&d), None);
        assert_eq!(progress(&d), Some(BenchProgress::default()));
        // A NaN sent for none (an older sender), or a non-finite value, reads as none.
        for bad in [f64::NAN, f64::INFINITY] {
            let mut m = d.clone();
            m.avg_reward = Some(bad);
            m.progress = Some(v1::BenchProgress {
                best_avg_reward: Some(bad),
                ..Default::default()
            });
            let m = v1::TransitionBatch::decode(m.encode_to_vec().as_slice()).unwrap();
            assert_eq!(avg_reward(&m), None);
            assert_eq!(progress(&m).and_then(|p| p.best_avg_reward), None);
        }
        // A sender without progress.
        let mut m = d;
        m.progress = None;
        assert_eq!(progress(&m), None);
        // A NaN handed in by the host is not sent.
        src.avg_reward = Some(f64::NAN);
        assert_eq!(batch_message("e", 3, 2, &src).avg_reward, None);
    }

    /// Field 11 was a plain `double` before it became `optional`: an old sender's value (or its
    /// NaN for none) is read by the new message.
    #[test]
    fn reads_the_plain_double_of_older_senders() {
        #[derive(Clone, PartialEq, prost::Message)]
        struct Old {
            #[prost(double, tag = "11")]
            avg_reward: f64,
        }
        for (sent, read) in [(0.125, Some(0.125)), (f64::NAN, None), (0.0, None)] {
            let bytes = Old { avg_reward: sent }.encode_to_vec();
            let d = v1::TransitionBatch::decode(bytes.as_slice()).unwrap();
            assert_eq!(avg_reward(&d), read, "sent {sent}");
        }
    }
}
