//! Discrete PID for the four motors (plant-spec §6): integral of e·dt, derivative on the error with
//! e_prev initialised to the first error, no anti-windup, optional output clamp, and an optional
//! first-order low-pass on the derivative term (not in the paper; docs/robustness.md).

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
    /// N of the derivative filter: D acts on an exponential average of de/dt with weight 1/N.
    derivative_filter: Option<u32>,
    d_filtered: PerWing,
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
            derivative_filter: None,
            d_filtered: [0.0; 4],
        })
    }

    /// Low-pass the derivative term: D acts on d̂ ← d̂ + (de/dt − d̂)/N (d̂ starts at 0, which is
    /// the first update's de/dt too). On a bench with measurement noise the raw de/dt turns the
    /// angle's jitter into torque jitter of D·√2·σ/dt_c; the average divides that by about √(2N − 1)
    /// at the cost of N − 1 updates of lag on the derivative alone (P and I see the raw error).
    /// `None` or N = 1 is the plain PID.
    pub fn with_derivative_filter(mut self, n: Option<u32>) -> Result<Self, ControlError> {
        if n == Some(0) {
            return Err(ControlError::Invalid {
                field: "derivative_filter",
                reason: "a derivative filter averages over at least 1 update, got 0".into(),
            });
        }
        self.derivative_filter = n;
        Ok(self)
    }

    /// One controller update on the error `e` (rad): u = P e + I ∫e dt + D de/dt.
    pub fn update(&mut self, e: PerWing) -> PerWing {
        let prev = self.e_prev.unwrap_or(e);
        let g = self.gains;
        let mut u = [0.0; 4];
        for i in 0..4 {
            self.integral[i] += e[i] * self.dt_c;
            let mut de = (e[i] - prev[i]) / self.dt_c;
            if let Some(n) = self.derivative_filter {
                self.d_filtered[i] += (de - self.d_filtered[i]) / f64::from(n);
                de = self.d_filtered[i];
            }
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
        self.d_filtered = [0.0; 4];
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
    fn the_derivative_filter_averages_de_dt_only() {
        let g = PidGains {
            p: 1.0,
            i: 0.0,
            d: 1e-3,
        };
        let mut plain = Pid::new(g, 1e-3, None).unwrap();
        let mut filtered = Pid::new(g, 1e-3, None)
            .unwrap()
            .with_derivative_filter(Some(4))
            .unwrap();
        let errors = [0.0, 0.1, 0.1, 0.1];
        let (mut up, mut uf) = (Vec::new(), Vec::new());
        for e in errors {
            up.push(plain.update([e; 4])[0]);
            uf.push(filtered.update([e; 4])[0]);
        }
        // de/dt jumps to 100 once: the plain D gives 0.1 once, the filter 0.1/4 then decays by 3/4.
        assert!((up[1] - (0.1 + 0.1)).abs() < 1e-12, "{up:?}");
        assert!((uf[1] - (0.1 + 0.025)).abs() < 1e-12, "{uf:?}");
        assert!((uf[2] - (0.1 + 0.025 * 0.75)).abs() < 1e-12, "{uf:?}");
        assert_eq!(up[3], 0.1);
        // N = 1 is the plain PID, and reset forgets the average.
        let mut one = Pid::new(g, 1e-3, None)
            .unwrap()
            .with_derivative_filter(Some(1))
            .unwrap();
        let u1: Vec<f64> = errors.iter().map(|&e| one.update([e; 4])[0]).collect();
        assert_eq!(u1, up);
        filtered.reset();
        assert_eq!(filtered.update([0.3; 4])[0], 0.3);
        assert!(
            Pid::new(g, 1e-3, None)
                .unwrap()
                .with_derivative_filter(Some(0))
                .is_err()
        );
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
