//! A warm start: an experiment whose first actor is a stored one (docs/sim-to-bench.md). The shell
//! reads the source (a store, a file); this checks it is the experiment's network and hands it to
//! the learner before version 1 is published.

use concerto_learner::{LearnerError, WarmSource};
use concerto_sac::ActorSpec;
use thiserror::Error;

use crate::{Session, WarmStart};

/// A source's actor, read: its spec, its flat weights and what the lineage records of it.
#[derive(Debug, Clone)]
pub struct WarmActor {
    pub spec: ActorSpec,
    pub weights: Vec<f32>,
    pub from: WarmSource,
}

/// The prefix of a source that is an experiment of the learner that creates the new one.
pub const EXPERIMENT_PREFIX: &str = "experiment:";

impl WarmStart {
    /// The experiment id of an `experiment:ID` source (one of the creating learner's own).
    pub fn experiment(&self) -> Option<&str> {
        self.source.strip_prefix(EXPERIMENT_PREFIX)
    }
}

#[derive(Debug, Error)]
pub enum WarmStartError {
    /// The source is another network or sees another observation: its weights would mean
    /// something else here.
    #[error(
        "the source's actor is not this experiment's: the source has a {theirs}; this experiment has a {ours}"
    )]
    Mismatch { theirs: String, ours: String },
    #[error(transparent)]
    Learner(#[from] LearnerError),
}

impl WarmStartError {
    /// Refuses a source actor `theirs` unless it is `ours` exactly (kind, widths, observation
    /// layout, actions, log-σ bounds).
    pub fn check(theirs: &ActorSpec, ours: &ActorSpec) -> Result<(), WarmStartError> {
        if theirs == ours {
            return Ok(());
        }
        Err(WarmStartError::Mismatch {
            theirs: theirs.to_string(),
            ours: ours.to_string(),
        })
    }
}

impl Session {
    /// Start from `weights` of an actor of shape `spec` (flat order of `ActorSpec`), recorded in
    /// version 1's lineage as `from`. Refused unless `spec` is this experiment's actor spec exactly
    /// (kind, widths, observation layout, actions, log-σ bounds), and after version 1 exists.
    pub fn warm_start(
        &mut self,
        spec: &ActorSpec,
        weights: &[f32],
        from: WarmSource,
    ) -> Result<(), WarmStartError> {
        WarmStartError::check(spec, self.learner().sac().actor_spec())?;
        self.learner.warm_start(weights, from)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use concerto_learner::Publication;
    use concerto_plant::NamedCondition;

    use super::*;
    use crate::{Effects, Limits, RunSpec};

    #[derive(Default)]
    struct Kept(Vec<Publication>);
    impl Effects for Kept {
        fn publish(&mut self, p: &Publication) -> Result<(), String> {
            self.0.push(p.clone());
            Ok(())
        }
    }

    fn session(toml: &str) -> Session {
        let mut spec = RunSpec::new(NamedCondition::Hz40Standard);
        spec.config_toml = toml.into();
        Session::new(spec.resolve(&Limits::default()).unwrap()).unwrap()
    }

    fn from() -> WarmSource {
        WarmSource {
            source: "runs/sim".into(),
            version: 7,
            average: 2,
        }
    }

    #[test]
    fn version_one_is_the_given_actor_and_names_its_source() {
        let mut s = session("");
        let spec = s.learner().sac().actor_spec().clone();
        let w: Vec<f32> = (0..spec.num_params())
            .map(|i| (i as f32 * 0.01).sin())
            .collect();
        s.warm_start(&spec, &w, from()).unwrap();
        let mut fx = Kept::default();
        s.publish_pending(0, &mut fx).unwrap();
        assert_eq!(fx.0.len(), 1);
        assert_eq!(fx.0[0].weights, w, "bit for bit");
        assert_eq!(fx.0[0].lineage.branch, "warm_start");
        assert_eq!(fx.0[0].lineage.from, Some(from()));
        // Only before version 1: afterwards it would rewrite a published history.
        assert!(matches!(
            s.warm_start(&spec, &w, from()),
            Err(WarmStartError::Learner(LearnerError::Invalid(_)))
        ));
    }

    #[test]
    fn another_observation_is_another_network() {
        let mut s = session("[rollout]\nm_hist = 8\n");
        let theirs = session("").learner().sac().actor_spec().clone();
        let w = vec![0.0; theirs.num_params()];
        let e = s.warm_start(&theirs, &w, from()).unwrap_err().to_string();
        assert!(e.contains("m_hist 3") && e.contains("m_hist 8"), "{e}");
    }
}
