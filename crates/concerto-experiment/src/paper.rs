//! The paper's published numbers (Tables 3 and 4), for side-by-side comparisons.

use concerto_plant::NamedCondition;

/// Table 3 / Table 4 "best/final average reward" (cost, rad) for a classical-only cell.
pub fn classical_value(condition: NamedCondition, controller: &str, rate_hz: u32) -> Option<f64> {
    let col = match condition {
        NamedCondition::Hz20Standard => 0,
        NamedCondition::Hz40Standard => 1,
        NamedCondition::Hz40Maneuvering => 2,
        NamedCondition::Hz60Standard => 3,
        NamedCondition::Custom => return None,
    };
    let row: [f64; 4] = match (controller, rate_hz) {
        ("pid", 1000) | ("pd", 1000) => [0.0728, 0.217, 0.233, 0.343],
        ("pid", 2000) => [0.0389, 0.136, 0.146, 0.246],
        ("pi", 1000) => [0.191, 0.283, 0.329, 0.586],
        _ => return None,
    };
    Some(row[col])
}

/// Table 3's "1000 Hz PID+RL" best average reward.
pub fn pid_rl_value(condition: NamedCondition) -> Option<f64> {
    match condition {
        NamedCondition::Hz20Standard => Some(0.0265),
        NamedCondition::Hz40Standard => Some(0.0600),
        NamedCondition::Hz40Maneuvering => Some(0.0563),
        NamedCondition::Hz60Standard => Some(0.0883),
        NamedCondition::Custom => None,
    }
}
