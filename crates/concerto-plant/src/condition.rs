//! Operating conditions (Table 1) and custom ones: frequency, four amplitudes, four phases.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::fmt;
use std::str::FromStr;

use crate::{DEG, PerWing, PlantError};

/// One of Table 1's operating conditions, or a custom one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NamedCondition {
    #[serde(rename = "20hz-standard")]
    Hz20Standard,
    #[serde(rename = "40hz-standard")]
    Hz40Standard,
    #[serde(rename = "40hz-maneuvering")]
    Hz40Maneuvering,
    #[serde(rename = "60hz-standard")]
    Hz60Standard,
    Custom,
}

impl NamedCondition {
    /// Table 1's four conditions in the paper's order.
    pub const TABLE1: [NamedCondition; 4] = [
        NamedCondition::Hz20Standard,
        NamedCondition::Hz40Standard,
        NamedCondition::Hz40Maneuvering,
        NamedCondition::Hz60Standard,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            NamedCondition::Hz20Standard => "20hz-standard",
            NamedCondition::Hz40Standard => "40hz-standard",
            NamedCondition::Hz40Maneuvering => "40hz-maneuvering",
            NamedCondition::Hz60Standard => "60hz-standard",
            NamedCondition::Custom => "custom",
        }
    }

    /// The Table 1 condition; `None` for `Custom`, which needs explicit values.
    pub fn condition(self) -> Option<Condition> {
        let std60 = [60.0; 4];
        let (f, a) = match self {
            NamedCondition::Hz20Standard => (20.0, std60),
            NamedCondition::Hz40Standard => (40.0, std60),
            NamedCondition::Hz40Maneuvering => (40.0, [40.0, 80.0, 40.0, 80.0]),
            NamedCondition::Hz60Standard => (60.0, std60),
            NamedCondition::Custom => return None,
        };
        Some(Condition {
            name: self,
            frequency_hz: f,
            amplitudes_deg: a,
            phases_rad: Condition::DEFAULT_PHASES,
        })
    }
}

impl fmt::Display for NamedCondition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for NamedCondition {
    type Err = PlantError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let all = [
            NamedCondition::Hz20Standard,
            NamedCondition::Hz40Standard,
            NamedCondition::Hz40Maneuvering,
            NamedCondition::Hz60Standard,
            NamedCondition::Custom,
        ];
        all.into_iter()
            .find(|c| c.as_str().eq_ignore_ascii_case(s))
            .ok_or_else(|| PlantError::UnknownCondition(s.to_string()))
    }
}

/// A flapping condition: the CPG reference φ_ref,i = A_i sin(2πft + ϕ_i) of eq (1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Condition {
    pub name: NamedCondition,
    pub frequency_hz: f64,
    pub amplitudes_deg: PerWing,
    pub phases_rad: PerWing,
}

impl Condition {
    /// Forewings in phase, hindwings in anti-phase (plant-spec §6).
    pub const DEFAULT_PHASES: PerWing = [0.0, 0.0, PI, PI];

    /// A custom condition, validated.
    pub fn custom(
        frequency_hz: f64,
        amplitudes_deg: PerWing,
        phases_rad: Option<PerWing>,
    ) -> Result<Self, PlantError> {
        let c = Condition {
            name: NamedCondition::Custom,
            frequency_hz,
            amplitudes_deg,
            phases_rad: phases_rad.unwrap_or(Self::DEFAULT_PHASES),
        };
        c.validate()?;
        Ok(c)
    }

    /// Highest flapping frequency of a custom condition, Hz (Table 1's go to 60 Hz; a 0.5 ms
    /// control slot is 1/20 of a 100 Hz period).
    pub const MAX_FREQUENCY_HZ: f64 = 100.0;

    /// Frequency in (0, 100] Hz, every amplitude in (0°, 90°) in magnitude, phases finite.
    pub fn validate(&self) -> Result<(), PlantError> {
        if !(self.frequency_hz.is_finite()
            && self.frequency_hz > 0.0
            && self.frequency_hz <= Self::MAX_FREQUENCY_HZ)
        {
            return Err(PlantError::invalid(
                "frequency",
                self.frequency_hz,
                format!("must be in (0, {}] Hz", Self::MAX_FREQUENCY_HZ),
            ));
        }
        for (i, a) in self.amplitudes_deg.iter().enumerate() {
            let field = format!("amplitudes[{}]", i + 1);
            if !a.is_finite() {
                return Err(PlantError::invalid(field, *a, "must be finite"));
            }
            if a.abs() >= 90.0 {
                return Err(PlantError::invalid(
                    field,
                    *a,
                    "|amplitude| must be below the 90° damage limit",
                ));
            }
            if *a == 0.0 {
                return Err(PlantError::invalid(
                    field,
                    *a,
                    "must be non-zero (the tandem model normalises by it)",
                ));
            }
        }
        for (i, p) in self.phases_rad.iter().enumerate() {
            if !(p.is_finite() && p.abs() <= 1e3) {
                return Err(PlantError::invalid(
                    format!("phases[{}]", i + 1),
                    *p,
                    "must be finite",
                ));
            }
        }
        Ok(())
    }

    /// Amplitudes in rad.
    pub fn amplitudes_rad(&self) -> PerWing {
        self.amplitudes_deg.map(|a| a * DEG)
    }

    /// ω = 2πf, rad/s.
    pub fn omega(&self) -> f64 {
        2.0 * PI * self.frequency_hz
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for c in NamedCondition::TABLE1 {
            assert_eq!(c.as_str().parse::<NamedCondition>().unwrap(), c);
        }
        assert!("50hz".parse::<NamedCondition>().is_err());
    }

    #[test]
    fn bad_custom_values_name_the_field() {
        let e = Condition::custom(-1.0, [60.0; 4], None).unwrap_err();
        assert!(e.to_string().contains("frequency"), "{e}");
        let e = Condition::custom(40.0, [60.0, 90.0, 60.0, 60.0], None).unwrap_err();
        assert!(e.to_string().contains("amplitudes[2]"), "{e}");
        let e = Condition::custom(40.0, [60.0; 4], Some([0.0, f64::NAN, 0.0, 0.0])).unwrap_err();
        assert!(e.to_string().contains("phases[2]"), "{e}");
    }
}
