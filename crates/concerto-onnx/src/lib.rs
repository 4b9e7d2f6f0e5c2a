//! The deterministic actor as a standard ONNX model, so that a bench host in any language (Python,
//! C++, LabVIEW, Simulink) runs the policy it downloads with an off-the-shelf ONNX runtime.
//!
//! The model types are the official `onnx.proto` (proto/onnx/, onnx 1.23.2) compiled with protox and
//! prost: nothing here writes protobuf bytes by hand.
//!
//! The model ([`actor_model`], docs/bench-host.md "The ONNX model"):
//!
//! * input `obs`, float32 `[batch, obs_dim]` (the flat observation of eqs 95–97, concerto-policy's
//!   `ObsLayout` order; `batch` is dynamic);
//! * output `action`, float32 `[batch, act_dim]`: `tanh(μ)`, the deterministic action in [−1, 1]
//!   that `Policy::act(obs, None)` gives;
//! * outputs `mean` (μ) and `log_std` (log σ, squashed into `[log_std_min, log_std_max]`),
//!   float32 `[batch, act_dim]`: an exploring host samples `tanh(μ + σ·ε)`, `ε ~ N(0, I)`, as the
//!   Rust worker does.
//!
//! Opset [`OPSET`] of the default domain, IR version [`IR_VERSION`]; the actor spec (JSON) and the
//! caller's metadata (version, experiment) are in `metadata_props`.

mod actor;
mod graph;

pub use actor::{IR_VERSION, OPSET, actor_model, actor_model_bytes};

/// The generated `onnx` protobuf types (`ModelProto`, `GraphProto`, `NodeProto`, ...).
pub mod proto {
    #![allow(clippy::all, missing_docs, rustdoc::all)]
    include!(concat!(env!("OUT_DIR"), "/onnx.rs"));
}

/// Why a model could not be built.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    /// The actor spec or its weights are not a valid policy.
    #[error("not a valid actor: {0}")]
    Policy(#[from] concerto_policy::PolicyError),
    /// The actor spec could not be written as JSON metadata.
    #[error("actor spec as JSON: {0}")]
    Json(#[from] serde_json::Error),
}

#[cfg(target_endian = "big")]
compile_error!(
    "ONNX raw data is little-endian, and the initialisers are written with bytemuck casts"
);
