//! The learner's answers to bad input over real gRPC: status codes, messages, nothing stored; health
//! and chunked policy download.

use std::time::Duration;

use concerto_integration::*;
use concerto_proto::v1;
use concerto_proto::v1::learner_service_client::LearnerServiceClient;
use concerto_proto::v1::policy_service_client::PolicyServiceClient;
use tonic::Code;

#[test]
fn bad_batches_are_refused_with_the_right_code() -> anyhow::Result<()> {
    let _g = serial();
    let dir = scratch("errors");
    let cfg = small_config(&dir);
    let (port, mport) = (free_port(), free_port());
    let mut learner = start_learner(
        &dir.join("data"),
        port,
        mport,
        30.0,
        &dir.join("learner.log"),
    )?;
    let id = create_experiment(&learner.url, "err", &cfg, 3)?;
    let url = learner.url.clone();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let ch = tonic::transport::Endpoint::from_shared(url)?
            .timeout(Duration::from_secs(10))
            .connect()
            .await?;
        let mut health = tonic_health::pb::health_client::HealthClient::new(ch.clone());
        let h = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: String::new(),
            })
            .await?
            .into_inner();
        assert_eq!(
            h.status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32
        );

        let mut c = LearnerServiceClient::new(ch.clone());
        let reg = c
            .register(v1::RegisterRequest {
                experiment_id: id.clone(),
                worker_id: 7,
                ..Default::default()
            })
            .await?
            .into_inner();
        let od = reg.obs_dim as usize;
        let good = |seq: u64| v1::TransitionBatch {
            experiment_id: id.clone(),
            worker_id: 7,
            sequence: seq,
            policy_version: 1,
            count: 2,
            obs: vec![0.0; 2 * od],
            action: vec![0.0; 8],
            reward: vec![-0.1; 2],
            next_obs: vec![0.0; 2 * od],
            done: vec![false; 2],
            avg_reward: Some(0.1),
            progress: None,
            env_steps: 4,
            lease: 0,
        };
        let mut short = good(1);
        short.obs.pop();
        let e = c.push(short).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
        assert!(e.message().contains("obs has"), "{}", e.message());
        let mut nan = good(1);
        nan.next_obs[3] = f32::NAN;
        let e = c.push(nan).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
        assert!(
            e.message().contains("non-finite next_obs[3]"),
            "{}",
            e.message()
        );
        let mut act = good(1);
        act.action[1] = 2.0;
        assert_eq!(c.push(act).await.unwrap_err().code(), Code::InvalidArgument);
        let mut zero = good(0);
        zero.sequence = 0;
        assert_eq!(
            c.push(zero).await.unwrap_err().code(),
            Code::InvalidArgument
        );
        let mut unknown = good(1);
        unknown.experiment_id = "nope".into();
        assert_eq!(c.push(unknown).await.unwrap_err().code(), Code::NotFound);
        assert_eq!(
            c.register(v1::RegisterRequest {
                experiment_id: "nope".into(),
                worker_id: 0,
                ..Default::default()
            })
            .await
            .unwrap_err()
            .code(),
            Code::NotFound
        );

        // A good batch counts once, however often it is sent.
        let a = c.push(good(1)).await?.into_inner();
        assert_eq!((a.accepted, a.duplicate), (2, false));
        let a = c.push(good(1)).await?.into_inner();
        assert_eq!(
            (a.accepted, a.duplicate, a.worker_accepted_transitions),
            (0, true, 2)
        );

        let mut p = PolicyServiceClient::new(ch.clone());
        let v = p
            .latest_version(v1::LatestVersionRequest {
                experiment_id: id.clone(),
            })
            .await?
            .into_inner()
            .version;
        assert!(v >= 1);
        let mut s = p
            .get_policy(v1::GetPolicyRequest {
                experiment_id: id.clone(),
                version: v,
            })
            .await?
            .into_inner();
        let mut n = 0;
        let mut total = 0;
        while let Some(ch) = s.message().await? {
            assert_eq!(ch.offset, n as u64);
            n += ch.weights.len();
            total = ch.total;
        }
        assert_eq!(n as u64, total);
        assert_eq!(
            p.get_policy(v1::GetPolicyRequest {
                experiment_id: id.clone(),
                version: 999
            })
            .await
            .unwrap_err()
            .code(),
            Code::NotFound
        );
        anyhow::Ok(())
    })?;
    let s = status(&learner.url, "err")?;
    assert_eq!(
        u(&s, "transitions_accepted"),
        2,
        "nothing of a rejected batch may be stored: {s}"
    );
    let m = scrape(learner.metrics_port)?;
    assert!(
        m.contains("concerto_batches_rejected_total{experiment=\"err\"} 4"),
        "{m}"
    );
    learner.proc.sigterm();
    assert!(learner.proc.wait(Duration::from_secs(60))?);
    Ok(())
}
