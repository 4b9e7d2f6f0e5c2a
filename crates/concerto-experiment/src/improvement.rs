//! The paper's improvement over a baseline controller (Table 3, Table 4): how far below the
//! baseline's cost a policy's cost is. Every table, summary sentence and status line computes it
//! here, so they agree to the bit.

/// 1 − cost / baseline: 0.9 is 90 % below the baseline's cost, negative is worse than it.
/// `None` when the baseline has no positive cost to compare with.
pub fn improvement(cost: f64, baseline: f64) -> Option<f64> {
    (baseline > 0.0).then(|| 1.0 - cost / baseline)
}

/// [`improvement`] in percent.
pub fn improvement_pct(cost: f64, baseline: f64) -> Option<f64> {
    improvement(cost, baseline).map(|f| 100.0 * f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn below_the_baseline_is_positive_and_no_baseline_is_none() {
        assert_eq!(improvement(0.25, 1.0), Some(0.75));
        assert_eq!(improvement_pct(0.25, 1.0), Some(75.0));
        assert_eq!(improvement_pct(2.0, 1.0), Some(-100.0));
        assert_eq!(improvement(0.25, 0.0), None);
        assert_eq!(improvement(0.25, f64::NAN), None);
    }
}
