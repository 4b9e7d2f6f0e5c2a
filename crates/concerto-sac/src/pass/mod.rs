//! Forward and backward passes of SAC's networks for a group of `E` experiments of one shape,
//! every array with a leading network axis, the backward passes written out (no autodiff
//! graph): the matmuls are direct `gemm` calls with the bias add, ReLU and masks fused into one
//! loop over each output (`matmul.rs`, `mlp.rs`, `concerto.rs`); the tanh-Gaussian head, losses
//! and targets are a few floats per row (`squash.rs`, `update.rs`). burn's autodiff on the same
//! networks is the tests' reference (`tests_group::written_out_gradients_match_autodiff`). With
//! `E = 1` this is a single agent's update; every slice of a stacked op is computed as the solo
//! op would be, so an experiment's trajectory does not depend on the group it was updated in
//! (`tests_group::group_update_equals_solo`).

pub(crate) mod concerto;
pub(crate) mod matmul;
pub(crate) mod mlp;
pub(crate) mod squash;
pub(crate) mod stack;
pub(crate) mod vmath;

use crate::SacError;
use concerto::{ConcertoTape, StackedConcerto};
use mlp::{LayerGrads, MlpTape, StackedMlp};

/// Stacked actors of either kind.
#[derive(Clone)]
pub(crate) enum ActorNet {
    Mlp(Box<StackedMlp>),
    Concerto(Box<StackedConcerto>),
}

/// The tape of an [`ActorNet`] forward pass.
pub(crate) enum ActorTape {
    Mlp(Box<MlpTape>),
    Concerto(Box<ConcertoTape>),
}

impl ActorNet {
    /// `[mean | raw log σ]` per row, `[E, rows, 2·act]`, of `obs [E, rows, obs]`.
    pub(crate) fn forward(&self, obs: &[f32], rows: usize) -> (Vec<f32>, ActorTape) {
        match self {
            ActorNet::Mlp(m) => {
                let (out, tape) = m.forward(obs.to_vec(), rows);
                (out, ActorTape::Mlp(Box::new(tape)))
            }
            ActorNet::Concerto(c) => {
                let (out, tape) = c.forward(obs, rows);
                (out, ActorTape::Concerto(Box::new(tape)))
            }
        }
    }

    /// Weight gradients (in `ActorSpec` layer order) from `∂L/∂out`.
    pub(crate) fn backward(
        &self,
        tape: &ActorTape,
        dout: Vec<f32>,
    ) -> Result<LayerGrads, SacError> {
        match (self, tape) {
            (ActorNet::Mlp(m), ActorTape::Mlp(t)) => m
                .backward(t, dout, true, None)
                .0
                .ok_or_else(|| SacError::Internal("no actor gradients".into())),
            (ActorNet::Concerto(c), ActorTape::Concerto(t)) => Ok(c.backward(t, &dout)),
            _ => Err(SacError::Internal("actor tape of another kind".into())),
        }
    }
}
