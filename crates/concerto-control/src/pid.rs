//! Discrete PID for the four motors (plant-spec §6): integral of e·dt, derivative on the error with
//! e_prev initialised to the first error, no anti-windup, optional output clamp.

use concerto_plant::PerWing;

use crate::{ControlError, PidGains};

/// Four independent PID loops sharing gains and control period.
#[derive(Debug, Clone, PartialEq)]
pub struct Pid {
    gains: PidGains,
    dt_c: f64,
    clamp: Option<f64>,
    integral: PerWing,
    e_prev: Option<PerWing>,
}

impl Pid {
    /// `dt_c` is the controller's own period (1 ms at 1000 Hz, 0.5 ms at 2000 Hz).
    pub fn new(gains: PidGains, dt_c: f64, clamp: Option<f64>) -> Result<Self, ControlError> {
        gains.validate()?;
        if !(dt_c.is_finite() && dt_c > 0.0) {
            return Err(ControlError::Invalid {
                field: "dt_c",
                reason: format!("control period must be positive, got {dt_c}"),
            });
        }
        if let Some(c) = clamp
            && !(c.is_finite() && c > 0.0)
        {
            return Err(ControlError::Invalid {
                field: "clamp",
                reason: format!("torque clamp must be positive, got {c}"),
            });
        }
        Ok(Pid {
            gains,
            dt_c,
            clamp,
            integral: [0.0; 4],
            e_prev: None,
        })
    }

    /// One controller update on the error `e` (rad): u = P e + I ∫e dt + D de/dt.
    pub fn update(&mut self, e: PerWing) -> PerWing {
        let prev = self.e_prev.unwrap_or(e);
        let g = self.gains;
        let mut u = [0.0; 4];
        for i in 0..4 {
            self.integral[i] += e[i] * self.dt_c;
            let de = (e[i] - prev[i]) / self.dt_c;
            let v = g.p * e[i] + g.i * self.integral[i] + g.d * de;
            u[i] = match self.clamp {
                Some(c) => v.clamp(-c, c),
                None => v,
            };
        }
        self.e_prev = Some(e);
        u
    }

    pub fn reset(&mut self) {
        self.integral = [0.0; 4];
        self.e_prev = None;
    }

    pub fn gains(&self) -> PidGains {
        self.gains
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_update_has_no_derivative_kick() {
        let mut p = Pid::new(
            PidGains {
                p: 1.0,
                i: 0.0,
                d: 10.0,
            },
            1e-3,
            None,
        )
        .unwrap();
        assert_eq!(p.update([0.5; 4]), [0.5; 4]);
        // de/dt = 0.1/1e-3 = 100, times D = 10 → 1000, plus P·0.6.
        let u = p.update([0.6; 4]);
        assert!((u[0] - (0.6 + 1000.0)).abs() < 1e-9, "{u:?}");
    }

    #[test]
    fn integral_accumulates_e_dt_and_clamp_limits() {
        let mut p = Pid::new(
            PidGains {
                p: 0.0,
                i: 2.0,
                d: 0.0,
            },
            0.5,
            Some(1.5),
        )
        .unwrap();
        assert_eq!(p.update([1.0; 4])[0], 1.0);
        assert_eq!(p.update([1.0; 4])[0], 1.5); // 2·(0.5 + 0.5) = 2 clamped to 1.5
    }

    #[test]
    fn bad_gains_are_rejected() {
        assert!(
            Pid::new(
                PidGains {
                    p: f64::NAN,
                    i: 0.0,
                    d: 0.0
                },
                1e-3,
                None
            )
            .is_err()
        );
        assert!(Pid::new(PidGains::TABLE2, 0.0, None).is_err());
    }
}
