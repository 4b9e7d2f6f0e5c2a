//! Flat `Vec<f32>` views of burn modules: every float parameter in visit order (= struct field
//! order, `Vec` elements in order), each tensor row-major.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{Gradients, Tensor, TensorData};

use crate::SacError;

struct Collector {
    out: Vec<f32>,
    err: Option<String>,
}

impl ModuleVisitor for Collector {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        match param.val().into_data().try_into_vec::<f32>() {
            Ok(v) => self.out.extend_from_slice(&v),
            Err(e) => self.err = Some(format!("{e:?}")),
        }
    }
}

/// All float parameters of `module`, flattened in visit order.
pub(crate) fn to_flat<M: Module>(module: &M) -> Result<Vec<f32>, SacError> {
    let mut c = Collector {
        out: Vec::new(),
        err: None,
    };
    module.visit(&mut c);
    match c.err {
        Some(e) => Err(SacError::Internal(e)),
        None => Ok(c.out),
    }
}

struct Loader<'a> {
    data: &'a [f32],
    pos: usize,
}

impl ModuleMapper for Loader<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, old, mapper) = param.consume();
        let shape = old.shape();
        let n = shape.num_elements();
        let device = old.device();
        let autodiff = old.is_autodiff();
        let tracked = old.is_require_grad();
        let values = self.data[self.pos..self.pos + n].to_vec();
        self.pos += n;
        let mut t = Tensor::<D>::from_data(TensorData::new(values, shape), &device);
        if autodiff {
            t = t.autodiff();
        }
        if tracked {
            t = t.require_grad();
        }
        // Same ParamId: optimiser state (keyed by id) stays attached to the parameter.
        Param::from_mapped_value(id, t, mapper)
    }
}

/// Replaces every float parameter of `module` by the next values of `data` (visit order),
/// keeping parameter ids. The caller must have checked `data.len() == module.num_params()`.
pub(crate) fn load_flat<M: Module>(module: M, data: &[f32]) -> M {
    module.map(&mut Loader { data, pos: 0 })
}

struct GradCollector<'a> {
    grads: &'a Gradients,
    out: Vec<f32>,
    err: Option<String>,
}

impl ModuleVisitor for GradCollector<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let value = param.val();
        match value.grad(self.grads) {
            Some(g) => match g.into_data().try_into_vec::<f32>() {
                Ok(v) => self.out.extend_from_slice(&v),
                Err(e) => self.err = Some(format!("{e:?}")),
            },
            // No gradient reached this parameter: zero.
            None => self
                .out
                .extend(std::iter::repeat_n(0.0, value.shape().num_elements())),
        }
    }
}

/// Gradients of all float parameters of `module` (visit order, same layout as [`to_flat`]).
pub(crate) fn grads_flat<M: Module>(module: &M, grads: &Gradients) -> Result<Vec<f32>, SacError> {
    let mut c = GradCollector {
        grads,
        out: Vec::new(),
        err: None,
    };
    module.visit(&mut c);
    match c.err {
        Some(e) => Err(SacError::Internal(e)),
        None => Ok(c.out),
    }
}
