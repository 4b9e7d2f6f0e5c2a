//! `concerto.v1.ExperimentSpec` ⇄ [`RunSpec`]: the protocol's form of the one experiment
//! description, and [`observation_proto`], the host contract a registration answers with. Only the
//! shape is checked here; [`RunSpec::resolve`] checks the values.
//!
//! The one place the experiment core meets the protocol: concerto-experiment knows no protobuf,
//! concerto-proto no experiment; the learner server, the worker and the `experiment` commands
//! all convert through here.

use concerto_experiment::{ComposerChoice, RunSpec, SpecError, WarmStart, truncate};
use concerto_proto::v1;

fn four(field: &str, v: &[f64]) -> Result<Option<[f64; 4]>, SpecError> {
    match v.len() {
        0 => Ok(None),
        4 => Ok(Some([v[0], v[1], v[2], v[3]])),
        n => Err(SpecError::new(
            field,
            format!("needs exactly four values, got {n}"),
        )),
    }
}

pub fn from_proto(p: &v1::ExperimentSpec) -> Result<RunSpec, SpecError> {
    let parse = |field: &str, s: &str| -> SpecError {
        SpecError::new(field, format!("`{}` is not one I know", truncate(s, 64)))
    };
    let condition = p.condition.parse().map_err(|_| {
        SpecError::new(
            "condition",
            format!(
                "`{}` is not 20hz-standard, 40hz-standard, 40hz-maneuvering, 60hz-standard or custom",
                truncate(&p.condition, 64)
            ),
        )
    })?;
    let controller = if p.controller.is_empty() {
        concerto_rollout::TrainController::Pid
    } else {
        p.controller
            .parse()
            .map_err(|e: String| SpecError::new("controller", truncate(&e, 128)))?
    };
    let actor = if p.actor.is_empty() {
        None
    } else {
        Some(p.actor.parse().map_err(|_| parse("actor", &p.actor))?)
    };
    let mut composer: ComposerChoice = p
        .composer_mode
        .parse()
        .map_err(|e: String| SpecError::new("composer_mode", truncate(&e, 128)))?;
    if p.no_composer {
        if !matches!(composer, ComposerChoice::Config | ComposerChoice::None) {
            return Err(SpecError::new(
                "no_composer",
                format!("contradicts composer_mode `{}`", composer.as_str()),
            ));
        }
        composer = ComposerChoice::None;
    }
    Ok(RunSpec {
        condition,
        frequency_hz: p.frequency_hz,
        amplitudes_deg: four("amplitudes_deg", &p.amplitudes_deg)?,
        phases_rad: four("phases_rad", &p.phases_rad)?,
        controller,
        preset: if p.preset.is_empty() {
            "default".into()
        } else {
            p.preset.clone()
        },
        actor,
        composer,
        seed: p.seed,
        config_toml: p.config_toml.clone(),
        plant_toml: p.plant_toml.clone(),
        max_env_steps: p.max_env_steps,
        worker_share: p.worker_share,
        realism_toml: p.realism_toml.clone(),
        warm_start: p.warm_start.as_ref().map(|w| WarmStart {
            source: w.source.clone(),
            version: w.version,
            average: w.average.max(1),
        }),
    })
}

pub fn to_proto(s: &RunSpec) -> v1::ExperimentSpec {
    v1::ExperimentSpec {
        condition: s.condition.to_string(),
        controller: s.controller.as_str().to_string(),
        preset: s.preset.clone(),
        config_toml: s.config_toml.clone(),
        seed: s.seed,
        actor: match s.actor {
            Some(concerto_policy::ActorKind::Concerto) => "concerto".into(),
            Some(concerto_policy::ActorKind::Mlp) => "mlp".into(),
            None => String::new(),
        },
        no_composer: s.composer == ComposerChoice::None,
        composer_mode: s.composer.as_str().to_string(),
        frequency_hz: s.frequency_hz,
        amplitudes_deg: s.amplitudes_deg.map(Vec::from).unwrap_or_default(),
        phases_rad: s.phases_rad.map(Vec::from).unwrap_or_default(),
        plant_toml: s.plant_toml.clone(),
        max_env_steps: s.max_env_steps,
        worker_share: s.worker_share,
        realism_toml: s.realism_toml.clone(),
        warm_start: s.warm_start.as_ref().map(|w| v1::WarmStart {
            source: w.source.clone(),
            version: w.version,
            average: w.average,
        }),
    }
}

/// The spec as `ListExperiments` shows it: without its TOML texts, so that a list stays small
/// whatever the experiments hold (`GetExperiment` has the resolved configuration).
pub fn row_proto(s: &RunSpec) -> v1::ExperimentSpec {
    v1::ExperimentSpec {
        config_toml: String::new(),
        plant_toml: String::new(),
        realism_toml: String::new(),
        ..to_proto(s)
    }
}

/// [`HostContract`](concerto_experiment::HostContract) → `RegisterResponse.observation`.
pub fn observation_proto(h: &concerto_experiment::HostContract) -> v1::ObservationSpec {
    let sup = h.supervisor.as_ref();
    v1::ObservationSpec {
        n_ref: h.layout.n_ref as u32,
        m_hist: h.layout.m_hist as u32,
        wings: h.layout.wings as u32,
        frequency_hz: h.frequency_hz,
        amplitudes_rad: h.amplitudes_rad.to_vec(),
        phases_rad: h.phases_rad.to_vec(),
        dt_s: h.dt_s,
        torque_scale: h.torque_scale,
        controller: h.controller.as_str().to_string(),
        supervisor_deg: h.supervisor_deg,
        supervisor_rad: sup.map(|s| s.threshold_rad),
        supervisor_horizon_s: sup.map_or(0.0, |s| s.horizon_s),
        supervisor_kp: sup.map_or(0.0, |s| s.brake_p),
        supervisor_kd: sup.map_or(0.0, |s| s.brake_d),
        angle_filter_slots: h.layout.angle_filter_slots,
        classical_derivative_filter: h.classical.and_then(|c| c.derivative_filter),
        classical_kp: h.classical.map_or(0.0, |c| c.gains.p),
        classical_ki: h.classical.map_or(0.0, |c| c.gains.i),
        classical_kd: h.classical.map_or(0.0, |c| c.gains.d),
        classical_period_s: h.classical.map_or(0.0, |c| c.period_s),
        classical_clamp_nm: h.classical.and_then(|c| c.clamp_nm),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips() {
        let mut s = RunSpec::new(concerto_plant::NamedCondition::Custom);
        s.frequency_hz = Some(30.0);
        s.amplitudes_deg = Some([50.0; 4]);
        s.composer = ComposerChoice::Guarded;
        s.actor = Some(concerto_policy::ActorKind::Mlp);
        s.seed = 7;
        s.config_toml = "[sac]\nbatch_size = 64\n".into();
        s.max_env_steps = Some(450_000);
        s.worker_share = Some(3);
        assert_eq!(from_proto(&to_proto(&s)).unwrap(), s);
        let d = RunSpec::new(concerto_plant::NamedCondition::Hz40Standard);
        assert_eq!(from_proto(&to_proto(&d)).unwrap(), d);
    }

    #[test]
    fn empty_fields_are_defaults_and_bad_ones_are_named() {
        let p = v1::ExperimentSpec {
            condition: "20hz-standard".into(),
            ..Default::default()
        };
        assert_eq!(
            from_proto(&p).unwrap(),
            RunSpec::new(concerto_plant::NamedCondition::Hz20Standard)
        );
        let bad = v1::ExperimentSpec {
            condition: "20hz-standard".into(),
            amplitudes_deg: vec![1.0],
            ..Default::default()
        };
        assert_eq!(from_proto(&bad).unwrap_err().field, "amplitudes_deg");
        let bad = v1::ExperimentSpec {
            condition: "x".repeat(10_000),
            ..Default::default()
        };
        let e = from_proto(&bad).unwrap_err().to_string();
        assert!(e.starts_with("condition:") && e.len() < 300, "{e}");
    }
}
