//! Window statistics of Algorithm 2 lines 1–2.

/// Least-squares line `y ≈ intercept + slope · x` through the window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LineFit {
    /// `VS_curr` of Algorithm 2 line 2: cost change per reward sample.
    pub slope: f64,
    /// `VI_curr` of Algorithm 2 line 2: fitted cost at the window's first sample (`x = 0`).
    pub intercept: f64,
}

/// `V_curr` of Algorithm 2 line 1: `sum(R_deque) / len(R_deque)` (eq 99). `NaN` for an empty window.
pub fn mean(rewards: &[f64]) -> f64 {
    rewards.iter().sum::<f64>() / rewards.len() as f64
}

/// `polyfit(R_deque)` of Algorithm 2 line 2: the degree-1 least-squares fit over `x = 0, 1, …, len − 1`
/// (numpy's `polyfit(range(len(R)), R, 1)`), so the intercept is the fitted cost at the oldest sample
/// and the slope is per sample. Computed in the centred form (`x − x̄`) for accuracy.
///
/// A single sample has no slope: the fit is then `slope = 0`, `intercept = sample` (numpy would warn
/// and return an arbitrary rank-deficient solution). An empty window gives `NaN`s.
pub fn polyfit(rewards: &[f64]) -> LineFit {
    let n = rewards.len();
    if n < 2 {
        let y = rewards.first().copied().unwrap_or(f64::NAN);
        return LineFit {
            slope: 0.0,
            intercept: y,
        };
    }
    let x_mean = (n - 1) as f64 / 2.0;
    let y_mean = mean(rewards);
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (i, &y) in rewards.iter().enumerate() {
        let dx = i as f64 - x_mean;
        sxy += dx * (y - y_mean);
        sxx += dx * dx;
    }
    let slope = sxy / sxx;
    LineFit {
        slope,
        intercept: y_mean - slope * x_mean,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_recovers_exact_line() {
        let f = polyfit(&[0.0, 2.0, 4.0, 6.0, 8.0]);
        assert_eq!(f.slope, 2.0);
        assert_eq!(f.intercept, 0.0);
        let f = polyfit(&[3.0, 1.0]);
        assert_eq!((f.slope, f.intercept), (-2.0, 3.0));
    }

    #[test]
    fn fit_of_one_sample_is_flat() {
        assert_eq!(
            polyfit(&[1.5]),
            LineFit {
                slope: 0.0,
                intercept: 1.5
            }
        );
    }

    #[test]
    fn mean_is_line_one() {
        assert_eq!(mean(&[1.0, 2.0, 3.0, 6.0]), 3.0);
    }

    #[test]
    fn fitted_line_mean_equals_window_mean() {
        // The identity V = I + S·(n−1)/2 that makes line 27 unreachable for equal-length windows.
        let r = [0.3, 1.7, 0.2, 5.0, 2.2, 0.9];
        let f = polyfit(&r);
        let v = f.intercept + f.slope * (r.len() - 1) as f64 / 2.0;
        assert!((v - mean(&r)).abs() < 1e-12);
    }
}
