//! The critic backward's weight gradients as work two threads share. The backward's chain
//! (`∂L/∂z_l`, layer by layer) has to run in order, but its weight gradients `a_{l−1}ᵀ ∂L/∂z_l`
//! are one independent product per layer and network that nothing but the optimiser step waits
//! for: a quarter of an update's multiply-adds. The critic half publishes the chain, then works
//! through the products front to back; the actor half, once its own work is done, takes them
//! back to front. Each product is computed once, by whichever thread locks it first, and the
//! same arithmetic gives the same bits on either, so the gradients do not depend on who computed
//! what (`update::step` with two threads).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, OnceLock};

use crate::pass::mlp::{LayerGrads, MlpTape, StackedMlp};

/// One product: network `k`'s `(∂L/∂W_l, ∂L/∂b_l)`.
type Cell = Mutex<Option<(Vec<f32>, Vec<f32>)>>;

/// The weight gradients of one critic backward, `layers × networks` products.
pub(crate) struct SharedGrads {
    layers: usize,
    networks: usize,
    /// The forward tape and the chain's `∂L/∂z_l`, once the critic half has them.
    chain: OnceLock<(MlpTape, Vec<Vec<f32>>)>,
    /// Product `(l, k)` at `l · networks + k`.
    cells: Vec<Cell>,
    /// The critic half has returned (or unwound): a helper waiting for the chain stops.
    closed: AtomicBool,
}

/// Marks `SharedGrads::closed` when dropped, however the critic half ends.
pub(crate) struct CloseOnDrop<'a>(pub(crate) &'a SharedGrads);

impl Drop for CloseOnDrop<'_> {
    fn drop(&mut self) {
        self.0.closed.store(true, Ordering::Release);
    }
}

impl SharedGrads {
    pub(crate) fn new(net: &StackedMlp) -> Self {
        let (layers, networks) = (net.w.len(), net.n);
        SharedGrads {
            layers,
            networks,
            chain: OnceLock::new(),
            cells: (0..layers * networks).map(|_| Mutex::new(None)).collect(),
            closed: AtomicBool::new(false),
        }
    }

    /// The critic half: runs the chain from `dout`, publishes it, computes every product the
    /// helper has not taken, and returns all of them as [`StackedMlp::backward`]'s weight
    /// gradients would be.
    pub(crate) fn compute(&self, net: &StackedMlp, tape: MlpTape, dout: Vec<f32>) -> LayerGrads {
        let dzs = net.backward_dz(&tape, dout);
        let (tape, dzs) = self.chain.get_or_init(|| (tape, dzs));
        for i in 0..self.cells.len() {
            if let Ok(mut cell) = self.cells[i].try_lock() {
                self.fill(net, tape, dzs, i, &mut cell);
            }
        }
        let mut w = vec![Vec::new(); self.layers];
        let mut b = vec![Vec::new(); self.layers];
        for i in 0..self.cells.len() {
            // Blocks only on the one product the helper may still be computing. A helper that
            // panicked left its product `None` (a poisoned lock): computed here instead.
            let mut cell = self.cells[i].lock().unwrap_or_else(|e| e.into_inner());
            self.fill(net, tape, dzs, i, &mut cell);
            let (gw, gb) = cell.take().unwrap_or_default();
            let l = i / self.networks;
            w[l].extend_from_slice(&gw);
            b[l].extend_from_slice(&gb);
        }
        LayerGrads { w, b }
    }

    /// The actor half, after its own work: waits for the chain (unless the critic half has
    /// already returned), then computes, last first, the products nobody has started.
    pub(crate) fn help(&self, net: &StackedMlp) {
        let (tape, dzs) = loop {
            if let Some(chain) = self.chain.get() {
                break chain;
            }
            if self.closed.load(Ordering::Acquire) {
                return;
            }
            std::hint::spin_loop();
        };
        for i in (0..self.cells.len()).rev() {
            if self.closed.load(Ordering::Acquire) {
                return;
            }
            if let Ok(mut cell) = self.cells[i].try_lock() {
                self.fill(net, tape, dzs, i, &mut cell);
            }
        }
    }

    fn fill(
        &self,
        net: &StackedMlp,
        tape: &MlpTape,
        dzs: &[Vec<f32>],
        i: usize,
        cell: &mut Option<(Vec<f32>, Vec<f32>)>,
    ) {
        if cell.is_none() {
            let (l, k) = (i / self.networks, i % self.networks);
            *cell = Some(net.weight_grads(tape, &dzs[l], l, k));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two stacked ReLU networks `[5, 7, 6, 1]` and a forward pass of 9 rows.
    fn net_and_pass() -> (StackedMlp, MlpTape, Vec<f32>) {
        let dims = vec![5, 7, 6, 1];
        let n = 2;
        let val = |i: usize, salt: f32| ((i as f32 + salt) * 0.731).sin();
        let w = (0..3)
            .map(|l| {
                (0..n * dims[l] * dims[l + 1])
                    .map(|i| val(i, l as f32))
                    .collect()
            })
            .collect();
        let b = (0..3)
            .map(|l| {
                (0..n * dims[l + 1])
                    .map(|i| 0.1 * val(i, 9.0 + l as f32))
                    .collect()
            })
            .collect();
        let net = StackedMlp { n, dims, w, b };
        let rows = 9;
        let x: Vec<f32> = (0..n * rows * 5).map(|i| val(i, 0.5)).collect();
        let (out, tape) = net.forward(x, rows);
        let dout = out.iter().map(|q| 2.0 * (q - 0.3)).collect();
        (net, tape, dout)
    }

    fn bits(g: &LayerGrads) -> Vec<u32> {
        g.w.iter()
            .chain(&g.b)
            .flatten()
            .map(|x| x.to_bits())
            .collect()
    }

    #[test]
    fn the_products_are_the_backward_pass_weight_gradients_whoever_computes_them() {
        let (net, tape, dout) = net_and_pass();
        let (want, _) = net.backward(&tape, dout.clone(), true, None);
        let want = bits(&want.expect("weight gradients"));

        let (_, tape, _) = net_and_pass();
        let alone = SharedGrads::new(&net).compute(&net, tape, dout.clone());
        assert_eq!(bits(&alone), want, "one thread");

        for _ in 0..20 {
            let (_, tape, _) = net_and_pass();
            let shared = SharedGrads::new(&net);
            let got = std::thread::scope(|s| {
                s.spawn(|| shared.help(&net));
                let _close = CloseOnDrop(&shared);
                shared.compute(&net, tape, dout.clone())
            });
            assert_eq!(bits(&got), want, "with a helper");
        }
    }

    #[test]
    fn a_helper_waiting_for_the_chain_stops_when_the_critic_half_returns_without_one() {
        let (net, _, _) = net_and_pass();
        let shared = SharedGrads::new(&net);
        std::thread::scope(|s| {
            let helper = s.spawn(|| shared.help(&net));
            drop(CloseOnDrop(&shared));
            helper.join().expect("the helper returns");
        });
    }
}
