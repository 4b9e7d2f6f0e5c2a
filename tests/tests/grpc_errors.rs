//! The learner's answers to bad input over real gRPC: status codes, messages, nothing stored; health,
//! chunked policy download (flat and ONNX) and the observation contract a foreign host receives.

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
                format: 0,
            })
            .await?
            .into_inner();
        let mut flat = Vec::new();
        let mut total = 0;
        while let Some(ch) = s.message().await? {
            assert_eq!(ch.offset, flat.len() as u64);
            flat.extend_from_slice(&ch.weights);
            total = ch.total;
        }
        assert_eq!(flat.len() as u64, total);

        // The same version as an ONNX model: bytes in chunks, the flat weights as its layers.
        let mut s = p
            .get_policy(v1::GetPolicyRequest {
                experiment_id: id.clone(),
                version: v,
                format: v1::PolicyFormat::Onnx as i32,
            })
            .await?
            .into_inner();
        let mut model = Vec::new();
        while let Some(ch) = s.message().await? {
            assert_eq!(ch.format, v1::PolicyFormat::Onnx as i32);
            assert_eq!(ch.offset, model.len() as u64);
            assert!(ch.weights.is_empty());
            model.extend_from_slice(&ch.model);
            total = ch.total;
        }
        assert_eq!(model.len() as u64, total);
        let m = <concerto_onnx::proto::ModelProto as prost::Message>::decode(&model[..])?;
        let meta: std::collections::HashMap<_, _> = m
            .metadata_props
            .iter()
            .map(|p| (p.key().to_string(), p.value().to_string()))
            .collect();
        assert_eq!(meta["experiment_id"], id);
        assert_eq!(meta["version"], v.to_string());
        let layers: Vec<f32> = m
            .graph
            .as_ref()
            .map(|g| g.initializer.iter())
            .into_iter()
            .flatten()
            .filter(|t| t.name().starts_with("layer"))
            .flat_map(|t| bytemuck::pod_collect_to_vec::<u8, f32>(t.raw_data()))
            .collect();
        assert_eq!(layers, flat, "the ONNX layers are the flat weights");
        let e = p
            .get_policy(v1::GetPolicyRequest {
                experiment_id: id.clone(),
                version: v,
                format: 7,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
        assert!(e.message().contains("format 7"), "{}", e.message());

        // What a foreign host builds its observation from (docs/bench-host.md).
        let o = reg.observation.expect("RegisterResponse.observation");
        assert_eq!((o.n_ref, o.m_hist, o.wings), (3, 3, 4));
        assert_eq!(4 * (o.n_ref + 2 * o.m_hist), reg.obs_dim);
        assert_eq!((o.dt_s, o.torque_scale), (0.0005, 0.5));
        assert_eq!((o.amplitudes_rad.len(), o.phases_rad.len()), (4, 4));
        assert_eq!(o.controller, "pid");
        // The threshold as configured (exactly 60, not 60 converted twice), and the radians
        // the comparison uses.
        assert_eq!(o.supervisor_deg, Some(60.0));
        assert_eq!(
            o.supervisor_rad,
            Some(60.0 * (std::f64::consts::PI / 180.0))
        );
        assert_eq!((o.supervisor_kp, o.supervisor_kd), (0.48, 7e-4));
        // The classical partner in full: Table 2's gains, its period, no clamp by default.
        assert_eq!(
            (o.classical_kp, o.classical_ki, o.classical_kd),
            (0.48, 2.0e-5, 7e-4)
        );
        assert_eq!(o.classical_period_s, 0.001);
        assert_eq!(o.classical_clamp_nm, None);
        assert_eq!(reg.env_steps, 0, "nothing counted for a new worker id");
        assert_eq!(
            (o.angle_filter_slots, o.classical_derivative_filter),
            (None, None),
            "raw angles and the plain PID unless the experiment asks"
        );
        assert_eq!(
            p.get_policy(v1::GetPolicyRequest {
                experiment_id: id.clone(),
                version: 999,
                format: 0,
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

    // An experiment that filters the angles (and its partner's derivative) tells its hosts so;
    // one that asks for a filter of 0 slots is refused naming the setting, and not created.
    let filt = dir.join("filter.toml");
    std::fs::write(
        &filt,
        "[sac]\nlearning_starts = 256\n\n[rollout]\nm_hist = 8\nangle_filter_slots = 4\nclassical_derivative_filter = 2\n",
    )?;
    let fid = create_experiment(&learner.url, "filt", &filt, 3)?;
    let bad = dir.join("bad-filter.toml");
    std::fs::write(&bad, "[rollout]\nangle_filter_slots = 0\n")?;
    let e = cli(&[
        "experiment",
        "create",
        "--learner",
        &learner.url,
        "--id",
        "bad-filter",
        "--config",
        &bad.display().to_string(),
    ])
    .expect_err("a filter of 0 slots is refused");
    assert!(e.to_string().contains("angle_filter_slots"), "{e}");
    let url = learner.url.clone();
    rt.block_on(async move {
        let mut c = LearnerServiceClient::connect(url).await?;
        let reg = c
            .register(v1::RegisterRequest {
                experiment_id: fid,
                worker_id: 1,
                ..Default::default()
            })
            .await?
            .into_inner();
        let o = reg.observation.expect("RegisterResponse.observation");
        assert_eq!((o.m_hist, o.angle_filter_slots), (8, Some(4)));
        assert_eq!(o.classical_derivative_filter, Some(2));
        assert_eq!(reg.obs_dim, 4 * (3 + 2 * 8));
        let missing = c
            .register(v1::RegisterRequest {
                experiment_id: "bad-filter".into(),
                worker_id: 1,
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(missing.code(), Code::NotFound, "{}", missing.message());
        anyhow::Ok(())
    })?;
    learner.proc.sigterm();
    assert!(learner.proc.wait(Duration::from_secs(60))?);
    Ok(())
}
