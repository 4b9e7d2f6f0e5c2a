//! Compiles proto/concerto/v1/*.proto with protox (pure Rust: no protoc needed) and tonic-prost-build.

use std::path::PathBuf;

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("../../proto");
    let files = [
        "concerto/v1/experiment.proto",
        "concerto/v1/learner.proto",
        "concerto/v1/policy.proto",
    ];
    for f in &files {
        println!("cargo:rerun-if-changed={}", root.join(f).display());
    }
    let fds = protox::compile(files, [&root])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("concerto_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .codec_path("crate::codec::StrictCodec")
        .compile_fds(fds)?;
    if std::env::var_os("CARGO_FEATURE_STANDARD_SERVERS").is_some() {
        standard_servers(&root)?;
    }
    Ok(())
}

/// The servers of gRPC's own health and reflection services (proto/grpc, copied from grpc-proto),
/// generated with the strict codec so that a message that does not decode is INVALID_ARGUMENT as
/// on every concerto service. Their messages are tonic-health's and tonic-reflection's, whose
/// service implementations the learner wraps: only the decoding is ours.
fn standard_servers(root: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    let files = [
        "grpc/health/v1/health.proto",
        "grpc/reflection/v1/reflection.proto",
        "grpc/reflection/v1alpha/reflection.proto",
    ];
    for f in &files {
        println!("cargo:rerun-if-changed={}", root.join(f).display());
    }
    let fds = protox::compile(files, [root])?;
    tonic_prost_build::configure()
        .build_client(false)
        .build_server(true)
        .codec_path("crate::codec::StrictCodec")
        .extern_path(".grpc.health.v1", "::tonic_health::pb")
        .extern_path(".grpc.reflection.v1", "::tonic_reflection::pb::v1")
        .extern_path(
            ".grpc.reflection.v1alpha",
            "::tonic_reflection::pb::v1alpha",
        )
        .compile_fds(fds)?;
    Ok(())
}
