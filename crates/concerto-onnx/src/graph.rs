//! A small builder over the generated `onnx` types: named float initialisers, nodes, typed inputs
//! and outputs. One place knows how an ONNX graph is spelled; `actor.rs` says what the graph is.

use crate::proto::{
    GraphProto, NodeProto, TensorProto, TensorShapeProto, TypeProto, ValueInfoProto, tensor_proto,
    tensor_shape_proto, type_proto,
};

/// A graph under construction.
#[derive(Default)]
pub struct Graph {
    graph: GraphProto,
}

/// A tensor dimension: fixed, or named (dynamic).
pub enum Dim {
    Fixed(usize),
    Named(&'static str),
}

fn value_info(name: &str, dims: &[Dim]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|d| tensor_shape_proto::Dimension {
            value: Some(match d {
                Dim::Fixed(n) => tensor_shape_proto::dimension::Value::DimValue(*n as i64),
                Dim::Named(s) => tensor_shape_proto::dimension::Value::DimParam(s.to_string()),
            }),
            denotation: None,
        })
        .collect();
    ValueInfoProto {
        name: Some(name.to_string()),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: Some(tensor_proto::DataType::Float as i32),
                shape: Some(TensorShapeProto { dim }),
            })),
            denotation: None,
        }),
        ..Default::default()
    }
}

impl Graph {
    pub fn new(name: &str, doc: &str) -> Self {
        Graph {
            graph: GraphProto {
                name: Some(name.to_string()),
                doc_string: Some(doc.to_string()),
                ..Default::default()
            },
        }
    }

    pub fn input(&mut self, name: &str, dims: &[Dim]) {
        self.graph.input.push(value_info(name, dims));
    }

    pub fn output(&mut self, name: &str, dims: &[Dim]) {
        self.graph.output.push(value_info(name, dims));
    }

    /// A float32 initialiser of shape `dims` (row-major `values`, little-endian raw data).
    pub fn float(&mut self, name: &str, dims: &[usize], values: &[f32]) -> String {
        debug_assert_eq!(dims.iter().product::<usize>(), values.len());
        self.graph.initializer.push(TensorProto {
            name: Some(name.to_string()),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: Some(tensor_proto::DataType::Float as i32),
            raw_data: Some(bytemuck::cast_slice(values).to_vec()),
            ..Default::default()
        });
        name.to_string()
    }

    /// An int64 initialiser of shape `[values.len()]` (Slice's starts, ends, axes).
    pub fn int64s(&mut self, name: &str, values: &[i64]) -> String {
        self.graph.initializer.push(TensorProto {
            name: Some(name.to_string()),
            dims: vec![values.len() as i64],
            data_type: Some(tensor_proto::DataType::Int64 as i32),
            raw_data: Some(bytemuck::cast_slice(values).to_vec()),
            ..Default::default()
        });
        name.to_string()
    }

    /// A node `op(inputs) -> [output]`; returns the output's name.
    pub fn node(&mut self, op: &str, inputs: &[&str], output: &str) -> String {
        self.graph.node.push(NodeProto {
            op_type: Some(op.to_string()),
            name: Some(format!("{output}_{op}")),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.to_string()],
            ..Default::default()
        });
        output.to_string()
    }

    /// `x[:, start..end]` (opset ≥ 10 Slice: starts, ends and axes are inputs).
    pub fn columns(&mut self, x: &str, start: usize, end: usize, output: &str) -> String {
        let s = self.int64s(&format!("{output}_starts"), &[start as i64]);
        let e = self.int64s(&format!("{output}_ends"), &[end as i64]);
        let a = self.int64s(&format!("{output}_axes"), &[1]);
        self.node("Slice", &[x, &s, &e, &a], output)
    }

    /// `x · W + b` with `W [in, out]` and `b [out]` (Gemm, no transposes).
    pub fn dense(&mut self, x: &str, w: &str, b: &str, output: &str) -> String {
        self.node("Gemm", &[x, w, b], output)
    }

    pub fn finish(self) -> GraphProto {
        self.graph
    }
}
