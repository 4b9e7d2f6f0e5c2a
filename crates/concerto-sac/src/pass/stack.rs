//! Per-experiment flat parameter vectors (the source of truth, the checkpoint format) to
//! stacked arrays with a leading network axis, and gradients back. One copy each way per
//! update; the flat orders are `ActorSpec`'s (actor) and `critic.rs`'s (twin critics).

use super::ActorNet;
use super::concerto::StackedConcerto;
use super::mlp::{LayerGrads, StackedMlp};
use crate::{ActorKind, ActorSpec, SacError};

/// The twin critic's layer widths `[in, h₀, h₁, …, 1]` and where each piece sits in its flat
/// vector: `w_first [in, 2h₀]` (columns `0..h₀` critic 1), `b_first [2h₀]`, every stacked
/// weight `[2, i, o]`, then every stacked bias `[2, 1, o]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct CriticShape {
    dims: Vec<usize>,
}

impl CriticShape {
    pub(crate) fn new(in_dim: usize, hidden: &[usize]) -> Self {
        let mut dims = vec![in_dim];
        dims.extend_from_slice(hidden);
        dims.push(1);
        CriticShape { dims }
    }

    fn layers(&self) -> usize {
        self.dims.len() - 1
    }

    /// Offsets of every layer's weight and bias in the flat vector.
    fn offsets(&self) -> (Vec<usize>, Vec<usize>) {
        let (i0, h0) = (self.dims[0], self.dims[1]);
        let mut w = vec![0];
        let mut b = vec![i0 * 2 * h0];
        let mut pos = b[0] + 2 * h0;
        for l in 1..self.layers() {
            w.push(pos);
            pos += 2 * self.dims[l] * self.dims[l + 1];
        }
        for l in 1..self.layers() {
            b.push(pos);
            pos += 2 * self.dims[l + 1];
        }
        (w, b)
    }

    /// Number of parameters of one twin critic.
    pub(crate) fn num_params(&self) -> usize {
        let (_, b) = self.offsets();
        b[b.len() - 1] + 2 * self.dims[self.layers()]
    }

    /// The twin critics of `flats.len()` experiments as `N = 2E` stacked networks (experiment
    /// `e`'s critic `j` is network `2e + j`).
    pub(crate) fn stack(&self, flats: &[&[f32]]) -> StackedMlp {
        let n = 2 * flats.len();
        let (ow, ob) = self.offsets();
        let (i0, h0) = (self.dims[0], self.dims[1]);
        let mut w = Vec::with_capacity(self.layers());
        let mut b = Vec::with_capacity(self.layers());
        // The first layer is one [in, 2h₀] matrix per experiment: split its column halves.
        let mut w0 = Vec::with_capacity(n * i0 * h0);
        let mut b0 = Vec::with_capacity(n * h0);
        for f in flats {
            for j in 0..2 {
                for r in 0..i0 {
                    let row = ow[0] + r * 2 * h0 + j * h0;
                    w0.extend_from_slice(&f[row..row + h0]);
                }
                b0.extend_from_slice(&f[ob[0] + j * h0..ob[0] + (j + 1) * h0]);
            }
        }
        w.push(w0);
        b.push(b0);
        for l in 1..self.layers() {
            let (i, o) = (self.dims[l], self.dims[l + 1]);
            let mut wl = Vec::with_capacity(n * i * o);
            let mut bl = Vec::with_capacity(n * o);
            for f in flats {
                wl.extend_from_slice(&f[ow[l]..ow[l] + 2 * i * o]);
                bl.extend_from_slice(&f[ob[l]..ob[l] + 2 * o]);
            }
            w.push(wl);
            b.push(bl);
        }
        StackedMlp {
            n,
            dims: self.dims.clone(),
            w,
            b,
        }
    }

    /// Gradients of `e` experiments' stacked critics back into one flat vector each.
    pub(crate) fn unstack(&self, g: LayerGrads, e: usize) -> Result<Vec<Vec<f32>>, SacError> {
        let (ow, ob) = self.offsets();
        let (i0, h0) = (self.dims[0], self.dims[1]);
        let mut out = vec![vec![0.0f32; self.num_params()]; e];
        let mut gw = g.w.into_iter();
        let mut gb = g.b.into_iter();
        let missing = || SacError::Internal("missing critic gradient".into());
        let w0 = gw.next().ok_or_else(missing)?;
        let b0 = gb.next().ok_or_else(missing)?;
        for (k, flat) in out.iter_mut().enumerate() {
            for j in 0..2 {
                let net = 2 * k + j;
                for r in 0..i0 {
                    let row = ow[0] + r * 2 * h0 + j * h0;
                    let src = (net * i0 + r) * h0;
                    flat[row..row + h0].copy_from_slice(&w0[src..src + h0]);
                }
                flat[ob[0] + j * h0..ob[0] + (j + 1) * h0]
                    .copy_from_slice(&b0[net * h0..(net + 1) * h0]);
            }
        }
        for l in 1..self.layers() {
            let (i, o) = (self.dims[l], self.dims[l + 1]);
            let wl = gw.next().ok_or_else(missing)?;
            let bl = gb.next().ok_or_else(missing)?;
            for (k, flat) in out.iter_mut().enumerate() {
                let (sw, sb) = (2 * i * o, 2 * o);
                flat[ow[l]..ow[l] + sw].copy_from_slice(&wl[k * sw..(k + 1) * sw]);
                flat[ob[l]..ob[l] + sb].copy_from_slice(&bl[k * sb..(k + 1) * sb]);
            }
        }
        Ok(out)
    }
}

/// The actors of `flats.len()` experiments of one `spec`, stacked (`N = E`).
pub(crate) fn stack_actor(spec: &ActorSpec, flats: &[&[f32]]) -> ActorNet {
    let e = flats.len();
    let mut w = Vec::new();
    let mut b = Vec::new();
    let mut pos = 0;
    for (i, o) in spec.layers() {
        let mut wl = Vec::with_capacity(e * i * o);
        let mut bl = Vec::with_capacity(e * o);
        for f in flats {
            wl.extend_from_slice(&f[pos..pos + i * o]);
            bl.extend_from_slice(&f[pos + i * o..pos + i * o + o]);
        }
        pos += i * o + o;
        w.push(wl);
        b.push(bl);
    }
    match spec.kind {
        ActorKind::Mlp => {
            let mut dims = vec![spec.layout.obs_dim()];
            dims.extend(spec.layers().iter().map(|&(_, o)| o));
            ActorNet::Mlp(Box::new(StackedMlp { n: e, dims, w, b }))
        }
        ActorKind::Concerto => {
            let take3 = |v: Vec<Vec<f32>>| -> [Vec<f32>; 3] {
                let mut it = v.into_iter();
                let mut next = || it.next().expect("Concerto actor has three layers");
                [next(), next(), next()]
            };
            ActorNet::Concerto(Box::new(StackedConcerto {
                e,
                obs: spec.layout.obs_dim(),
                feat: spec.layout.feature_dim(),
                hidden: spec.concerto_hidden,
                out: 2 * spec.act_dim,
                features: concerto_policy::feature_matrix(&spec.layout),
                w: take3(w),
                b: take3(b),
            }))
        }
    }
}

/// Actor gradients of `e` experiments back into one flat vector each (`ActorSpec` order).
pub(crate) fn unstack_actor(
    spec: &ActorSpec,
    g: LayerGrads,
    e: usize,
) -> Result<Vec<Vec<f32>>, SacError> {
    let mut out = vec![Vec::with_capacity(spec.num_params()); e];
    for ((i, o), (gw, gb)) in spec.layers().into_iter().zip(g.w.into_iter().zip(g.b)) {
        for (k, flat) in out.iter_mut().enumerate() {
            flat.extend_from_slice(&gw[k * i * o..(k + 1) * i * o]);
            flat.extend_from_slice(&gb[k * o..(k + 1) * o]);
        }
    }
    Ok(out)
}
