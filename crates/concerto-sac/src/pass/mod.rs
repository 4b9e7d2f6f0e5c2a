//! Forward and backward passes of SAC's networks for a group of `E` experiments of one shape,
//! every tensor with a leading network axis, the backward passes written out (no autodiff
//! graph, no module rebuilt from flat vectors): burn (flex backend) runs the batched matmuls
//! and the elementwise ops of the hidden layers; the tanh-Gaussian head, losses and targets are
//! a few floats per row and run on the host (`squash.rs`, `group.rs`). With `E = 1` this is a
//! single agent's update; every slice of a stacked op is computed as the solo op would be, so an
//! experiment's trajectory does not depend on the group it was updated in
//! (`tests::group_update_equals_solo`).

pub(crate) mod concerto;
pub(crate) mod mlp;
pub(crate) mod squash;
pub(crate) mod stack;

use burn::tensor::Tensor;

use crate::SacError;
use concerto::{ConcertoTape, StackedConcerto};
use mlp::{LayerGrads, MlpTape, StackedMlp};

/// A tensor's values on the host, row-major.
pub(crate) fn host<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, SacError> {
    t.into_data()
        .try_into_vec::<f32>()
        .map_err(|e| SacError::Backend(format!("{e:?}")))
}

/// Stacked actors of either kind (boxed: a tensor handle is large, the Concerto net holds seven).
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
    /// `[mean | raw log σ]` per row, `[E, B, 2·act]`, of `obs [E, B, obs]`.
    pub(crate) fn forward(&self, obs: Tensor<3>) -> (Tensor<3>, ActorTape) {
        match self {
            ActorNet::Mlp(m) => {
                let (out, tape) = m.forward(obs);
                (out, ActorTape::Mlp(Box::new(tape)))
            }
            ActorNet::Concerto(c) => {
                let (out, tape) = c.forward(obs);
                (out, ActorTape::Concerto(Box::new(tape)))
            }
        }
    }

    /// Weight gradients (in `ActorSpec` layer order) from `∂L/∂out`.
    pub(crate) fn backward(
        &self,
        tape: &ActorTape,
        dout: Tensor<3>,
    ) -> Result<LayerGrads, SacError> {
        match (self, tape) {
            (ActorNet::Mlp(m), ActorTape::Mlp(t)) => m
                .backward(t, dout, true, None)
                .0
                .ok_or_else(|| SacError::Backend("no actor gradients".into())),
            (ActorNet::Concerto(c), ActorTape::Concerto(t)) => Ok(c.backward(t, dout)),
            _ => Err(SacError::Backend("actor tape of another kind".into())),
        }
    }
}
