//! Adam and Lion on flat `f32` parameter vectors (host side).
//!
//! burn's `ModuleOptimizer` (`AdamConfig` / `LionConfig`) was the first implementation; it
//! runs ~12 small tensor ops per parameter tensor (≈150 ops per SAC update) and measured ~14 %
//! of the update time on the flex backend. The same formulas on one contiguous vector cost a
//! few µs, and their state is plain vectors, so checkpoints hold it exactly. burn's
//! optimisers stay the reference: the tests below step a module with `burn::optim::AdamConfig`
//! / `LionConfig` and with this code on the same gradients and require the same weights.
//!
//! * Adam (Kingma & Ba; torch / burn form): `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
//!   `θ ← θ − lr · (m / (1−β₁ᵗ)) / (√(v / (1−β₂ᵗ)) + ε)`.
//! * Lion (Chen et al. 2023, as in burn): `c = β₁m + (1−β₁)g`, `θ ← θ − lr · sign(c)`,
//!   `m ← β₂m + (1−β₂)g` (no weight decay).

use crate::config::{OptimizerKind, SacConfig};

/// Adam's moments below this magnitude are stored as zero. A parameter whose gradient stays zero (a dead
/// ReLU unit) has its moments decay geometrically into subnormal floats, where every `sqrt` and
/// multiply takes a microcode assist (measured: the Adam step was 9 % of an update, almost all of
/// it stalls on subnormals). 1e-30 is far below anything that can move a weight: √1e-30 = 1e-15
/// against ε = 1e-8.
const FLUSH_BELOW: f32 = 1e-30;

#[inline]
fn flush(x: f32) -> f32 {
    if x.abs() < FLUSH_BELOW { 0.0 } else { x }
}

/// Optimiser state for one flat parameter vector.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FlatOptimizer {
    pub kind: OptimizerKind,
    pub lr: f64,
    pub betas: [f64; 2],
    pub eps: f64,
    /// First moment (Adam) / momentum (Lion).
    pub m: Vec<f32>,
    /// Second moment (Adam; zeros for Lion).
    pub v: Vec<f32>,
    /// Steps taken.
    pub t: u64,
}

impl FlatOptimizer {
    pub fn new(cfg: &SacConfig, lr: f64, n: usize) -> Self {
        let betas = match cfg.optimizer {
            OptimizerKind::Adam => cfg.adam_betas,
            OptimizerKind::Lion => cfg.lion_betas,
        };
        Self {
            kind: cfg.optimizer,
            lr,
            betas,
            eps: cfg.adam_eps,
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    /// One descent step of `params` along `grads` (same length as the state).
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) {
        self.t += 1;
        let [b1, b2] = self.betas;
        let (fb1, fb2) = (b1 as f32, b2 as f32);
        let rule = match self.kind {
            OptimizerKind::Adam => {
                let t = self.t.min(i32::MAX as u64) as i32;
                let bc1 = 1.0 - b1.powi(t);
                let bc2 = 1.0 - b2.powi(t);
                Rule::Adam {
                    b1: fb1,
                    b2: fb2,
                    step: (self.lr / bc1) as f32,
                    inv_sqrt_bc2: (1.0 / bc2.sqrt()) as f32,
                    eps: self.eps as f32,
                }
            }
            OptimizerKind::Lion => Rule::Lion {
                b1: fb1,
                b2: fb2,
                lr: self.lr as f32,
            },
        };
        apply(rule, params, grads, &mut self.m, &mut self.v);
    }
}

/// One step's scalars of either rule.
#[derive(Clone, Copy)]
enum Rule {
    Adam {
        b1: f32,
        b2: f32,
        step: f32,
        inv_sqrt_bc2: f32,
        eps: f32,
    },
    Lion {
        b1: f32,
        b2: f32,
        lr: f32,
    },
}

/// The elementwise update, in 8-wide AVX where the CPU has it (half the instructions of the
/// SSE2 baseline build; the sqrt and division dominate, measured 6.6 % of an update). The same
/// IEEE operations in the same order either way (no FMA contraction), so the same bits.
fn apply(rule: Rule, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: the CPU has AVX, checked just above.
        return unsafe { apply_avx(rule, p, g, m, v) };
    }
    apply_loop(rule, p, g, m, v)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
fn apply_avx(rule: Rule, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    apply_loop(rule, p, g, m, v)
}

#[inline(always)]
fn apply_loop(rule: Rule, p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32]) {
    // Indexed over slices of one checked length: no bounds checks, so the loops vectorise
    // (the flush and the sign are compare-and-selects).
    let n = p.len().min(g.len()).min(m.len());
    let (p, g, m) = (&mut p[..n], &g[..n], &mut m[..n]);
    match rule {
        Rule::Adam {
            b1,
            b2,
            step,
            inv_sqrt_bc2,
            eps,
        } => {
            let n = n.min(v.len());
            let v = &mut v[..n];
            for i in 0..n {
                m[i] = flush(b1 * m[i] + (1.0 - b1) * g[i]);
                v[i] = flush(b2 * v[i] + (1.0 - b2) * g[i] * g[i]);
                p[i] -= step * m[i] / (v[i].sqrt() * inv_sqrt_bc2 + eps);
            }
        }
        Rule::Lion { b1, b2, lr } => {
            for i in 0..n {
                let c = b1 * m[i] + (1.0 - b1) * g[i];
                // sign(0) = 0 as in torch / burn (f32::signum(0.0) would be 1).
                let s = if c > 0.0 {
                    1.0
                } else if c < 0.0 {
                    -1.0
                } else {
                    0.0
                };
                p[i] -= lr * s;
                // No flush here: Lion steps by the sign of a subnormal momentum too, and the
                // paper preset stays the reference algorithm.
                m[i] = b2 * m[i] + (1.0 - b2) * g[i];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::critic::TwinCritic;
    use crate::flat::{grads_flat, load_flat, to_flat};
    use burn::module::Module;
    use burn::optim::{AdamConfig, GradientsParams, LionConfig};
    use burn::tensor::{Device, Tensor, TensorData};
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    /// A loss whose gradients reach every critic parameter.
    fn loss(c: &TwinCritic, x: &Tensor<2>) -> Tensor<1> {
        c.forward(x.clone().narrow(1, 0, 6), x.clone().narrow(1, 6, 2))
            .square()
            .mean()
    }

    /// This host-side optimiser against burn's `AdamConfig` / `LionConfig` (the reference the issue
    /// names) on the same module, gradients and hyper-parameters, over several steps.
    fn agrees_with_burn(cfg: &SacConfig, lr: f64) {
        let ad = Device::flex().autodiff();
        let mut rng = StdRng::seed_from_u64(3);
        let start = TwinCritic::new(8, &[16, 16], &mut rng, &ad);
        let xs: Vec<f32> = (0..32 * 8)
            .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
            .collect();
        let x = Tensor::<2>::from_data(TensorData::new(xs, [32, 8]), &ad);

        let mut burn_module = start.clone();
        let mut burn_opt = match cfg.optimizer {
            OptimizerKind::Adam => AdamConfig::new()
                .with_beta_1(cfg.adam_betas[0] as f32)
                .with_beta_2(cfg.adam_betas[1] as f32)
                .with_epsilon(cfg.adam_eps as f32)
                .init(),
            OptimizerKind::Lion => LionConfig::new()
                .with_beta_1(cfg.lion_betas[0] as f32)
                .with_beta_2(cfg.lion_betas[1] as f32)
                .init(),
        };
        let mut flat_module = start;
        let mut w = to_flat(&flat_module).unwrap();
        let mut ours = FlatOptimizer::new(cfg, lr, w.len());
        for step in 0..5 {
            let g = GradientsParams::from_grads(loss(&burn_module, &x).backward(), &burn_module);
            burn_module = burn_opt.step(lr, burn_module, g);
            let grads = grads_flat(&flat_module, &loss(&flat_module, &x).backward()).unwrap();
            ours.step(&mut w, &grads);
            flat_module = load_flat(flat_module, &w);
            let reference = to_flat(&burn_module.valid()).unwrap();
            for (i, (a, b)) in w.iter().zip(&reference).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
                    "{:?} step {step} param {i}: ours {a}, burn {b}",
                    cfg.optimizer
                );
            }
        }
    }

    #[test]
    fn adam_matches_burn_optim() {
        agrees_with_burn(&SacConfig::default(), 1e-2);
    }

    #[test]
    fn lion_matches_burn_optim() {
        agrees_with_burn(&SacConfig::paper(), 1e-2);
    }

    #[test]
    fn adam_first_step_is_lr_times_sign() {
        let cfg = SacConfig::default();
        let mut o = FlatOptimizer::new(&cfg, 0.1, 3);
        let mut p = vec![1.0, 1.0, 1.0];
        o.step(&mut p, &[2.0, -0.5, 0.0]);
        assert!((p[0] - 0.9).abs() < 1e-6 && (p[1] - 1.1).abs() < 1e-6 && p[2] == 1.0);
    }

    #[test]
    fn lion_steps_by_lr() {
        let cfg = SacConfig::paper();
        let mut o = FlatOptimizer::new(&cfg, 0.01, 2);
        let mut p = vec![0.0, 0.0];
        o.step(&mut p, &[3.0, 0.0]);
        assert_eq!(p, vec![-0.01, 0.0]);
        o.step(&mut p, &[-1e-6, 0.0]); // momentum still positive → keeps going down
        assert!((p[0] + 0.02).abs() < 1e-7);
    }
}
