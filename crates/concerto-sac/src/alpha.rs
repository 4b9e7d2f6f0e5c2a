//! The SAC temperature: a scalar `log α` with its own host-side optimiser step (the same Adam /
//! Lion formulas burn applies to tensors, on one `f64`), which keeps it cheap and trivially
//! checkpointable.

use crate::config::{OptimizerKind, SacConfig};

/// `log α` and the optimiser state for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Temperature {
    pub log_alpha: f64,
    /// First moment (Adam) / momentum (Lion).
    pub m: f64,
    /// Second moment (Adam only).
    pub v: f64,
    /// Steps taken.
    pub t: u64,
}

impl Temperature {
    pub fn new(alpha_init: f64) -> Self {
        Self {
            log_alpha: alpha_init.ln(),
            m: 0.0,
            v: 0.0,
            t: 0,
        }
    }

    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp()
    }

    /// One descent step on `log α` with gradient `grad`.
    pub fn step(&mut self, cfg: &SacConfig, grad: f64) {
        let lr = cfg.lr_alpha;
        self.t += 1;
        match cfg.optimizer {
            OptimizerKind::Adam => {
                let [b1, b2] = cfg.adam_betas;
                self.m = b1 * self.m + (1.0 - b1) * grad;
                self.v = b2 * self.v + (1.0 - b2) * grad * grad;
                let mh = self.m / (1.0 - b1.powi(self.t.min(i32::MAX as u64) as i32));
                let vh = self.v / (1.0 - b2.powi(self.t.min(i32::MAX as u64) as i32));
                self.log_alpha -= lr * mh / (vh.sqrt() + cfg.adam_eps);
            }
            OptimizerKind::Lion => {
                let [b1, b2] = cfg.lion_betas;
                let c = b1 * self.m + (1.0 - b1) * grad;
                // sign(0) = 0, as torch / burn `sign` (f64::signum(0.0) would be 1).
                let update = if c > 0.0 {
                    1.0
                } else if c < 0.0 {
                    -1.0
                } else {
                    0.0
                };
                self.m = b2 * self.m + (1.0 - b2) * grad;
                self.log_alpha -= lr * update;
            }
        }
    }
}
