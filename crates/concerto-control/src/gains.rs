//! Controller types and gains (Table 2: P = 0.48, I = 2e-5, D = 7e-4; §4.5 for PI and PD).

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

use crate::ControlError;

/// PID gains on the error e = φ_ref − φ in rad, output torque in N·m (action scale 1, plant-spec §1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    pub p: f64,
    pub i: f64,
    pub d: f64,
}

impl PidGains {
    /// Table 2.
    pub const TABLE2: PidGains = PidGains {
        p: 0.48,
        i: 2.0e-5,
        d: 7.0e-4,
    };

    pub fn validate(&self) -> Result<(), ControlError> {
        for (field, v) in [("p", self.p), ("i", self.i), ("d", self.d)] {
            if !v.is_finite() {
                return Err(ControlError::Invalid {
                    field,
                    reason: format!("gain must be finite, got {v}"),
                });
            }
        }
        Ok(())
    }
}

/// The classical controller families of §4.5.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    Pid,
    Pi,
    Pd,
}

impl ControllerKind {
    pub const ALL: [ControllerKind; 3] =
        [ControllerKind::Pid, ControllerKind::Pi, ControllerKind::Pd];

    /// Table 2's gains with the absent terms zeroed.
    pub fn default_gains(self) -> PidGains {
        let g = PidGains::TABLE2;
        match self {
            ControllerKind::Pid => g,
            ControllerKind::Pi => PidGains { d: 0.0, ..g },
            ControllerKind::Pd => PidGains { i: 0.0, ..g },
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            ControllerKind::Pid => "pid",
            ControllerKind::Pi => "pi",
            ControllerKind::Pd => "pd",
        }
    }
}

impl fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ControllerKind {
    type Err = ControlError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.as_str().eq_ignore_ascii_case(s))
            .ok_or_else(|| ControlError::Invalid {
                field: "controller",
                reason: format!("`{s}` is not pid, pi or pd"),
            })
    }
}
