//! No client can take another's place, fill the learner's tables with what it never delivered, or
//! finish someone else's experiment: rows 1–5 of the hostile-client probe, each against a real
//! learner over a raw client (concerto_proto's messages, no concerto-client logic in between).
//!
//! 1. a batch without a lease for an id a live worker holds is refused;
//! 2. a made-up lease is refused, and the victim keeps its id;
//! 3. refused batches take no lease (the lease table cannot be filled by them);
//! 4. names that never delivered a batch are reclaimed;
//! 5. step claims saturate and are bounded by what a batch's transitions account for.

use std::time::Duration;

use anyhow::Result;
use bytes::Bytes;
use concerto_integration::raw::{self, Raw};
use concerto_integration::*;
use concerto_proto::v1;
use prost::Message;
use tonic::Code;

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

struct Site {
    learner: Learner,
    raw: Raw,
    obs_dim: usize,
}

/// A learner with `flags` and the experiment `e` (max 450,000 env steps).
fn site(rt: &tokio::runtime::Runtime, name: &str, flags: &[&str]) -> Result<Site> {
    let dir = scratch(name);
    let log = dir.join("learner.log");
    let learner = start_learner_with(
        &dir.join("data"),
        free_port(),
        free_port(),
        600.0,
        &log,
        flags,
        &[],
    )?;
    let raw = rt.block_on(raw::connect_serving(&learner.url, Duration::from_secs(30)))?;
    let spec = v1::ExperimentSpec {
        condition: "40hz-standard".into(),
        controller: "pid".into(),
        preset: "default".into(),
        config_toml: raw::SMALL_TOML.into(),
        max_env_steps: Some(450_000),
        ..Default::default()
    };
    let _: v1::CreateExperimentResponse = rt
        .block_on(raw.call(
            raw::CREATE_EXPERIMENT,
            &v1::CreateExperimentRequest {
                spec: Some(spec),
                experiment_id: "e".into(),
            },
        ))
        .map_err(|s| anyhow::anyhow!("create: {}", raw::show(&s)))?;
    let g = rt.block_on(register(&raw, Reg::Fixed(0), 0))?;
    Ok(Site {
        learner,
        raw,
        obs_dim: g.obs_dim as usize,
    })
}

enum Reg<'a> {
    Fixed(u32),
    Named(&'a str),
}

async fn register(
    raw: &Raw,
    who: Reg<'_>,
    lease: u64,
) -> Result<v1::RegisterResponse, tonic::Status> {
    let (worker_id, worker_name) = match who {
        Reg::Fixed(id) => (id, String::new()),
        Reg::Named(n) => (0, n.to_string()),
    };
    raw.call(
        raw::REGISTER,
        &v1::RegisterRequest {
            experiment_id: "e".into(),
            worker_id,
            worker_name,
            lease,
        },
    )
    .await
}

fn batch(
    s: &Site,
    worker: u32,
    sequence: u64,
    lease: u64,
    count: usize,
    env_steps: u64,
) -> v1::TransitionBatch {
    let od = s.obs_dim;
    v1::TransitionBatch {
        experiment_id: "e".into(),
        worker_id: worker,
        sequence,
        count: count as u32,
        obs: vec![0.0; count * od],
        action: vec![0.0; count * 4],
        reward: vec![-0.1; count],
        next_obs: vec![0.0; count * od],
        done: vec![false; count],
        env_steps,
        lease,
        ..Default::default()
    }
}

async fn push(s: &Site, b: &v1::TransitionBatch) -> Result<v1::PushAck, tonic::Status> {
    s.raw.call(raw::PUSH, b).await
}

fn status(rt: &tokio::runtime::Runtime, s: &Site) -> Result<v1::ExperimentStatus> {
    rt.block_on(s.raw.call(
        raw::GET_EXPERIMENT,
        &v1::GetExperimentRequest {
            experiment_id: "e".into(),
        },
    ))
    .map_err(|e| anyhow::anyhow!("status: {}", raw::show(&e)))
}

fn code<T>(r: &Result<T, tonic::Status>) -> Option<Code> {
    r.as_ref().err().map(tonic::Status::code)
}

#[test]
fn no_client_can_push_as_a_worker_that_holds_its_lease() -> Result<()> {
    let _g = serial();
    let rt = runtime()?;
    let s = site(&rt, "lease-hijack", &[])?;
    let victim = rt.block_on(register(&s.raw, Reg::Fixed(7), 0))?;
    // The victim streams with its lease: the stream holds it.
    let (tx, mut acks) = rt.block_on(s.raw.open_stream(raw::PUSH_STREAM))?;
    let send = |seq: u64| {
        let b = batch(&s, 7, seq, victim.lease, 8, seq * 16);
        rt.block_on(tx.send(raw::Frame(vec![Bytes::from(b.encode_to_vec())])))
    };
    send(1)?;
    let a = rt.block_on(acks.message())?.map(raw::ack).transpose()?;
    assert!(
        a.as_ref().is_some_and(|a| a.accepted == 8),
        "the victim's first batch: {a:?}"
    );

    // Row 1: lease 0 under the victim's id while it streams.
    let r = rt.block_on(push(&s, &batch(&s, 7, 100, 0, 8, 0)));
    assert_eq!(code(&r), Some(Code::FailedPrecondition), "lease 0: {r:?}");
    // Row 2: a made-up lease, and a lease minted for another id.
    let other = rt.block_on(register(&s.raw, Reg::Fixed(8), 0))?;
    for lease in [12345, victim.lease ^ 1, other.lease] {
        let r = rt.block_on(push(&s, &batch(&s, 7, 100, lease, 8, 0)));
        assert_eq!(
            code(&r),
            Some(Code::FailedPrecondition),
            "lease {lease}: {r:?}"
        );
        let m = r.unwrap_err().message().to_string();
        assert!(m.contains("not issued by this learner"), "{m}");
    }
    // The victim's next batch is its own: accepted, not a duplicate.
    send(2)?;
    let a = rt.block_on(acks.message())?.map(raw::ack).transpose()?;
    assert!(
        a.as_ref().is_some_and(|a| a.accepted == 8 && !a.duplicate),
        "the victim's batch after the attempts: {a:?}"
    );
    // Its stream ends; a made-up lease is still refused, and the victim keeps its id.
    drop(tx);
    drop(acks);
    std::thread::sleep(Duration::from_millis(300));
    let r = rt.block_on(push(&s, &batch(&s, 7, 200, 999, 8, 0)));
    assert_eq!(
        code(&r),
        Some(Code::FailedPrecondition),
        "after the stream: {r:?}"
    );
    let again = rt.block_on(register(&s.raw, Reg::Fixed(7), victim.lease))?;
    assert_eq!((again.worker_id, again.lease), (7, victim.lease));
    let a = rt.block_on(push(&s, &batch(&s, 7, 3, victim.lease, 8, 48)))?;
    assert!(a.accepted == 8 && !a.duplicate, "{a:?}");
    let st = status(&rt, &s)?;
    let w = st
        .workers
        .iter()
        .find(|w| w.worker_id == 7)
        .expect("worker 7");
    assert_eq!((w.last_sequence, w.accepted_transitions), (3, 24), "{st:?}");
    Ok(())
}

#[test]
fn refused_batches_and_silent_names_fill_no_table() -> Result<()> {
    let _g = serial();
    let rt = runtime()?;
    let s = site(&rt, "lease-tables", &["--lease-secs", "1"])?;
    // Row 3: 4,096 refused pushes with distinct ids, each with a lease the learner issued.
    for id in 1000..1000 + 4096u32 {
        let g = rt.block_on(register(&s.raw, Reg::Fixed(id), 0))?;
        let r = rt.block_on(push(&s, &batch(&s, id, 1, g.lease, 0, 0)));
        assert_eq!(code(&r), Some(Code::InvalidArgument), "count 0: {r:?}");
        if id % 4 == 0 {
            let r = rt.block_on(push(
                &s,
                &batch(&s, id, 1, 0xdead_beef + u64::from(id), 8, 0),
            ));
            assert_eq!(
                code(&r),
                Some(Code::FailedPrecondition),
                "made-up lease: {r:?}"
            );
        }
    }
    let r = rt.block_on(register(&s.raw, Reg::Fixed(99), 0));
    assert!(
        r.is_ok(),
        "a legitimate Register after 4,096 refused batches: {r:?}"
    );

    // Row 4: 4,096 names that never deliver a batch.
    for i in 0..4096 {
        let r = rt.block_on(register(&s.raw, Reg::Named(&format!("silent-{i}")), 0));
        if let Err(e) = r {
            panic!("name {i}: {}", raw::show(&e));
        }
    }
    // Within their lease period the names are kept; after it, a new name takes a silent one's place.
    std::thread::sleep(Duration::from_millis(1200));
    let g = rt.block_on(register(&s.raw, Reg::Named("legitimate"), 0));
    assert!(g.is_ok(), "a new name after 4,096 silent ones: {g:?}");
    let g = g?;
    let a = rt.block_on(push(&s, &batch(&s, g.worker_id, 1, g.lease, 8, 16)))?;
    assert_eq!(a.accepted, 8);
    Ok(())
}

#[test]
fn no_step_claim_wraps_the_sum_or_finishes_an_experiment_it_did_not_fly() -> Result<()> {
    let _g = serial();
    let rt = runtime()?;
    let s = site(&rt, "step-claims", &[])?;
    let bound = 32 * 64 + 4096;
    // Row 5: one batch claiming 10^18 env steps.
    let g = rt.block_on(register(&s.raw, Reg::Fixed(1), 0))?;
    let a = rt.block_on(push(
        &s,
        &batch(&s, 1, 1, g.lease, 32, 1_000_000_000_000_000_000),
    ))?;
    assert!(
        !a.finished,
        "one batch finished a 450,000-step experiment: {a:?}"
    );
    // Two workers claiming 2^63 each.
    for w in [2, 3] {
        let g = rt.block_on(register(&s.raw, Reg::Fixed(w), 0))?;
        let a = rt.block_on(push(&s, &batch(&s, w, 1, g.lease, 32, 1 << 63)))?;
        assert!(!a.finished, "{a:?}");
    }
    // A batch labelled with a version the experiment never published: refused, nothing stored.
    let mut b = batch(&s, 1, 2, g.lease, 32, 100);
    b.policy_version = 999;
    let r = rt.block_on(push(&s, &b));
    assert_eq!(code(&r), Some(Code::InvalidArgument), "{r:?}");
    assert!(r.unwrap_err().message().contains("never published"));
    let st = status(&rt, &s)?;
    assert_eq!(st.transitions_accepted, 96);
    assert_eq!(
        st.env_steps,
        3 * bound,
        "claims cut to what 32 transitions account for: {st:?}"
    );
    assert_eq!(st.state, "running");
    drop(s.learner);
    Ok(())
}
