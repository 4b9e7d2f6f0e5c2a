//! `experiment apply`'s rule: a farm file's experiments against the ones the learner holds. An id
//! the learner has is re-applied (the learner answers it unchanged, or ALREADY_EXISTS for another
//! spec); the rest are new, and all of them must fit the learner's `--max-experiments` before
//! anything is created, so a farm file never lands half-way for lack of room.

use std::collections::BTreeSet;

/// A farm file's entries planned against the learner's experiments.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApplyPlan {
    /// Ids the learner does not hold yet (each counted once).
    pub new: BTreeSet<String>,
    /// Ids the learner holds already.
    pub existing: BTreeSet<String>,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{new} new experiments beside the {held} the learner holds would be {}, beyond its --max-experiments {max}; nothing was created",
    held + new
)]
pub struct TooMany {
    pub new: usize,
    pub held: usize,
    pub max: usize,
}

/// Plan `entries` (the farm file's ids) against `held` (the learner's ids) and its bound `max`
/// (0: none).
pub fn plan_apply<'a>(
    entries: impl IntoIterator<Item = &'a str>,
    held: &BTreeSet<String>,
    max: usize,
) -> Result<ApplyPlan, TooMany> {
    let (existing, new): (BTreeSet<String>, BTreeSet<String>) = entries
        .into_iter()
        .map(str::to_string)
        .partition(|id| held.contains(id));
    if max != 0 && held.len() + new.len() > max {
        return Err(TooMany {
            new: new.len(),
            held: held.len(),
            max,
        });
    }
    Ok(ApplyPlan { new, existing })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(v: &[&str]) -> BTreeSet<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn re_applied_ids_are_not_new_and_the_bound_counts_what_is_held() {
        let held = ids(&["a", "b"]);
        let p = plan_apply(["a", "c", "c", "d"], &held, 4).unwrap();
        assert_eq!(p.new, ids(&["c", "d"]));
        assert_eq!(p.existing, ids(&["a"]));
        assert_eq!(
            plan_apply(["a", "c", "d", "e"], &held, 4),
            Err(TooMany {
                new: 3,
                held: 2,
                max: 4
            })
        );
        // Re-applying what is there always fits, and 0 is no bound.
        assert!(plan_apply(["a", "b"], &held, 2).is_ok());
        assert!(plan_apply(["x"; 1], &ids(&[]), 0).is_ok());
        let e = plan_apply(["c", "d", "e"], &held, 4)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("would be 5") && e.contains("nothing was created"),
            "{e}"
        );
    }
}
