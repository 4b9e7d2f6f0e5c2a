//! Flat batches: `count` transitions as row-major arrays, as they travel over the wire, so that a
//! learner ingests them without one allocation per transition. [`FlatBatch::validate`] is the one
//! check of peer-provided transitions: whole batch, before anything of it is stored.

use crate::PolicyError;

/// `count` transitions as flat row-major arrays (what travels over the wire).
#[derive(Debug, Clone, Copy)]
pub struct FlatBatch<'a> {
    pub count: usize,
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: &'a [f32],
    pub next_obs: &'a [f32],
    pub done: &'a [bool],
}

impl FlatBatch<'_> {
    /// Check the whole batch against the learner's shapes (`obs_dim`, `act_dim` = 4); the first
    /// problem found is returned, naming the transition.
    pub fn validate(&self, obs_dim: usize, act_dim: usize) -> Result<(), PolicyError> {
        let n = self.count;
        let shape = |what: &str, got: usize, per: usize| -> Result<(), PolicyError> {
            if Some(got) != n.checked_mul(per) {
                return Err(PolicyError::BadTransition {
                    index: 0,
                    reason: format!(
                        "{what} has {got} values, expected count {n} × {per} = {}",
                        n.saturating_mul(per)
                    ),
                });
            }
            Ok(())
        };
        shape("obs", self.obs.len(), obs_dim)?;
        shape("next_obs", self.next_obs.len(), obs_dim)?;
        shape("action", self.action.len(), act_dim)?;
        shape("reward", self.reward.len(), 1)?;
        shape("done", self.done.len(), 1)?;
        for i in 0..n {
            let bad = |reason: String| PolicyError::BadTransition { index: i, reason };
            let obs = &self.obs[i * obs_dim..(i + 1) * obs_dim];
            let next = &self.next_obs[i * obs_dim..(i + 1) * obs_dim];
            let act = &self.action[i * act_dim..(i + 1) * act_dim];
            if !self.reward[i].is_finite() {
                return Err(bad("non-finite reward".into()));
            }
            if let Some(j) = obs.iter().position(|v| !v.is_finite()) {
                return Err(bad(format!("non-finite obs[{j}]")));
            }
            if let Some(j) = next.iter().position(|v| !v.is_finite()) {
                return Err(bad(format!("non-finite next_obs[{j}]")));
            }
            if let Some(j) = act.iter().position(|v| !v.is_finite() || v.abs() > 1.0) {
                return Err(bad(format!("action[{j}] = {} is not in [-1, 1]", act[j])));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_batch_validation_names_the_problem() {
        let obs = vec![0.0; 4];
        let act = vec![0.0; 4];
        let b = FlatBatch {
            count: 1,
            obs: &obs,
            action: &act,
            reward: &[0.0],
            next_obs: &obs[..3],
            done: &[false],
        };
        let e = b.validate(4, 4).unwrap_err().to_string();
        assert!(e.contains("next_obs has 3 values"), "{e}");
        let bad = vec![0.0, f32::NAN, 0.0, 0.0];
        let b = FlatBatch {
            count: 1,
            obs: &bad,
            action: &act,
            reward: &[0.0],
            next_obs: &obs,
            done: &[false],
        };
        assert!(
            b.validate(4, 4)
                .unwrap_err()
                .to_string()
                .contains("non-finite obs[1]")
        );
        let b = FlatBatch {
            count: 1,
            obs: &obs,
            action: &act,
            reward: &[0.0],
            next_obs: &obs,
            done: &[false],
        };
        assert!(b.validate(4, 4).is_ok());
    }
}
