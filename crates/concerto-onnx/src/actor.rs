//! The actor's forward pass (concerto-policy's `Policy::head` and `act_into`) as an ONNX graph.

use concerto_policy::{ActorKind, ActorSpec, Policy, feature_matrix};
use prost::Message;

use crate::OnnxError;
use crate::graph::{Dim, Graph};
use crate::proto::{ModelProto, OperatorSetIdProto, StringStringEntryProto};

/// Opset of the default (`ai.onnx`) domain the model is written for.
pub const OPSET: i64 = 21;
/// ONNX IR version (IR 10 goes with opset 21, onnx 1.16).
pub const IR_VERSION: i64 = 10;

/// The actor of `spec` with flat `weights` (concerto-policy's flat order) as an ONNX model;
/// `metadata` goes into `metadata_props` beside `actor_spec` (the spec as JSON).
///
/// Mlp: `Gemm → Relu → … → Gemm` (the head). Concerto (§3.6): `MatMul` by the feature matrix
/// (the tensor subtraction of eq-95 blocks), `Gemm` to `2H`, the gated unit `Sigmoid(gate) ⊙
/// value` (the tensor multiplication), `Gemm → Relu`, `Gemm` (the head). Both end in
/// `action = Tanh(mean)` and `log_std = lo + ½(hi − lo)(tanh(raw) + 1)`.
pub fn actor_model(
    spec: &ActorSpec,
    weights: &[f32],
    metadata: &[(&str, String)],
) -> Result<ModelProto, OnnxError> {
    // The one check of spec and weights (lengths, finiteness) that workers use too.
    Policy::from_weights(spec, weights)?;
    let act = spec.act_dim;
    let mut g = Graph::new(
        "concerto_actor",
        "ConcertoRL actor: obs [batch, obs_dim] -> action = tanh(mean), mean, log_std [batch, act_dim]",
    );
    g.input(
        "obs",
        &[Dim::Named("batch"), Dim::Fixed(spec.layout.obs_dim())],
    );
    let layers = spec.layers();
    let mut params = weights;
    let mut take = |g: &mut Graph, l: usize, (i, o): (usize, usize)| {
        let (w, rest) = params.split_at(i * o);
        let (b, rest) = rest.split_at(o);
        params = rest;
        (
            g.float(&format!("layer{l}.weight"), &[i, o], w),
            g.float(&format!("layer{l}.bias"), &[o], b),
        )
    };
    let last = layers.len() - 1;
    let head = match spec.kind {
        ActorKind::Mlp => {
            let mut x = "obs".to_string();
            for (l, &shape) in layers.iter().enumerate() {
                let (w, b) = take(&mut g, l, shape);
                let z = g.dense(&x, &w, &b, &format!("layer{l}"));
                x = if l == last {
                    z
                } else {
                    g.node("Relu", &[&z], &format!("hidden{l}"))
                };
            }
            x
        }
        ActorKind::Concerto => {
            let h = spec.concerto_hidden;
            let m = g.float(
                "feature_matrix",
                &[spec.layout.obs_dim(), spec.layout.feature_dim()],
                &feature_matrix(&spec.layout),
            );
            let f = g.node("MatMul", &["obs", &m], "features");
            let (w0, b0) = take(&mut g, 0, layers[0]);
            let z0 = g.dense(&f, &w0, &b0, "layer0");
            let gate = g.columns(&z0, 0, h, "gate");
            let value = g.columns(&z0, h, 2 * h, "value");
            let s = g.node("Sigmoid", &[&gate], "gate_sigmoid");
            let glu = g.node("Mul", &[&s, &value], "gated");
            let (w1, b1) = take(&mut g, 1, layers[1]);
            let z1 = g.dense(&glu, &w1, &b1, "layer1");
            let h1 = g.node("Relu", &[&z1], "mixed");
            let (w2, b2) = take(&mut g, 2, layers[2]);
            g.dense(&h1, &w2, &b2, "layer2")
        }
    };
    let mean = g.columns(&head, 0, act, "mean");
    let raw = g.columns(&head, act, 2 * act, "raw_log_std");
    g.node("Tanh", &[&mean], "action");
    let (lo, hi) = (spec.log_std_min, spec.log_std_max);
    let t = g.node("Tanh", &[&raw], "raw_tanh");
    let one = g.float("one", &[], &[1.0]);
    let half_range = g.float("half_log_std_range", &[], &[0.5 * (hi - lo)]);
    let lo = g.float("log_std_min", &[], &[lo]);
    let t1 = g.node("Add", &[&t, &one], "raw_tanh_plus_one");
    let scaled = g.node("Mul", &[&t1, &half_range], "log_std_scaled");
    g.node("Add", &[&scaled, &lo], "log_std");
    for name in ["action", "mean", "log_std"] {
        g.output(name, &[Dim::Named("batch"), Dim::Fixed(act)]);
    }
    let mut props = vec![StringStringEntryProto {
        key: Some("actor_spec".into()),
        value: Some(serde_json::to_string(spec)?),
    }];
    props.extend(metadata.iter().map(|(k, v)| StringStringEntryProto {
        key: Some(k.to_string()),
        value: Some(v.clone()),
    }));
    Ok(ModelProto {
        ir_version: Some(IR_VERSION),
        opset_import: vec![OperatorSetIdProto {
            domain: Some(String::new()),
            version: Some(OPSET),
        }],
        producer_name: Some("concerto".into()),
        producer_version: Some(env!("CARGO_PKG_VERSION").into()),
        doc_string: Some("ConcertoRL actor exported by concerto (docs/bench-host.md)".into()),
        graph: Some(g.finish()),
        metadata_props: props,
        ..Default::default()
    })
}

/// [`actor_model`] encoded: the bytes of an `.onnx` file.
pub fn actor_model_bytes(
    spec: &ActorSpec,
    weights: &[f32],
    metadata: &[(&str, String)],
) -> Result<Vec<u8>, OnnxError> {
    Ok(actor_model(spec, weights, metadata)?.encode_to_vec())
}

#[cfg(test)]
mod tests {
    use concerto_policy::ObsLayout;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    use super::*;
    use crate::proto::tensor_proto::DataType;

    fn spec(kind: ActorKind) -> ActorSpec {
        ActorSpec {
            layout: ObsLayout::new(3, 3),
            act_dim: 4,
            kind,
            mlp_hidden: vec![16, 8],
            concerto_hidden: 8,
            log_std_min: -5.0,
            log_std_max: 2.0,
        }
    }

    /// The model's float initialisers, in graph order, are the flat weights, layer by layer,
    /// weight then bias with the shapes of `ActorSpec::layers` — nothing reordered, nothing lost.
    #[test]
    fn initialisers_are_the_flat_weights_in_order() {
        for kind in [ActorKind::Mlp, ActorKind::Concerto] {
            let s = spec(kind);
            let w = s.init_weights(&mut StdRng::seed_from_u64(3));
            let bytes = actor_model_bytes(&s, &w, &[("version", "7".into())]).unwrap();
            let m = ModelProto::decode(&bytes[..]).unwrap();
            assert_eq!(m.ir_version, Some(IR_VERSION));
            assert_eq!(m.opset_import[0].version, Some(OPSET));
            let g = m.graph.unwrap();
            let layer_tensors: Vec<_> = g
                .initializer
                .iter()
                .filter(|t| t.name().starts_with("layer"))
                .collect();
            let mut flat = Vec::new();
            for (l, (i, o)) in s.layers().into_iter().enumerate() {
                let (wt, bt) = (layer_tensors[2 * l], layer_tensors[2 * l + 1]);
                assert_eq!(wt.name(), format!("layer{l}.weight"));
                assert_eq!(wt.dims, vec![i as i64, o as i64]);
                assert_eq!(bt.dims, vec![o as i64]);
                for t in [wt, bt] {
                    assert_eq!(t.data_type(), DataType::Float as i32);
                    flat.extend(bytemuck::pod_collect_to_vec::<u8, f32>(t.raw_data()));
                }
            }
            assert_eq!(flat, w);
            let outs: Vec<_> = g.output.iter().map(|o| o.name()).collect();
            assert_eq!(outs, ["action", "mean", "log_std"]);
            assert_eq!(g.input[0].name(), "obs");
            // Every node input is a graph input, an initialiser or an earlier node's output.
            let mut known: Vec<String> = g.initializer.iter().map(|t| t.name().into()).collect();
            known.push("obs".into());
            for n in &g.node {
                for i in &n.input {
                    assert!(known.contains(i), "{} reads undefined {i}", n.name());
                }
                known.extend(n.output.iter().cloned());
            }
            for o in outs {
                assert!(known.iter().any(|k| k == o), "output {o} is never produced");
            }
            let meta: Vec<_> = m.metadata_props.iter().map(|p| p.key()).collect();
            assert_eq!(meta, ["actor_spec", "version"]);
        }
    }

    #[test]
    fn a_bad_actor_is_refused() {
        let s = spec(ActorKind::Concerto);
        let mut w = s.init_weights(&mut StdRng::seed_from_u64(4));
        assert!(actor_model(&s, &w[1..], &[]).is_err());
        w[0] = f32::INFINITY;
        assert!(matches!(
            actor_model(&s, &w, &[]),
            Err(OnnxError::Policy(_))
        ));
    }
}
