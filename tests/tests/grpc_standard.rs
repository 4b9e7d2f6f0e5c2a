//! gRPC's own services on a real learner answer bad input as the concerto services do
//! (docs/service.md, "What a wrong or hostile client gets"): bytes that are not a
//! `HealthCheckRequest` are INVALID_ARGUMENT, a message over 64 MiB RESOURCE_EXHAUSTED; a
//! reflection stream answers its good requests and then ends with INVALID_ARGUMENT on one that
//! does not decode, on v1 and v1alpha.

use std::time::Duration;

use anyhow::Result;
use bytes::Bytes;
use concerto_integration::raw::{self, Checks, Frame, Raw};
use concerto_integration::*;
use prost::Message;
use tonic::{Code, Status, Streaming};

const CHECK: &str = "/grpc.health.v1.Health/Check";
const WATCH: &str = "/grpc.health.v1.Health/Watch";
const REFLECT_V1: &str = "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo";
const REFLECT_V1ALPHA: &str = "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo";

/// A `ListServices` request (v1 and v1alpha share the message's wire layout).
fn list_services() -> Vec<u8> {
    tonic_reflection::pb::v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(
            tonic_reflection::pb::v1::server_reflection_request::MessageRequest::ListServices(
                String::new(),
            ),
        ),
    }
    .encode_to_vec()
}

/// The next message of a raw stream, or its end, within 15 s.
async fn next(s: &mut Streaming<Bytes>) -> Result<Option<Bytes>, Status> {
    match tokio::time::timeout(Duration::from_secs(15), s.message()).await {
        Ok(r) => r,
        Err(_) => Err(Status::deadline_exceeded("test: no message within 15 s")),
    }
}

fn lists_learner(b: &Bytes) -> bool {
    tonic_reflection::pb::v1::ServerReflectionResponse::decode(b.clone()).is_ok_and(|r| {
        matches!(
            r.message_response,
            Some(
                tonic_reflection::pb::v1::server_reflection_response::MessageResponse::ListServicesResponse(l)
            ) if l.service.iter().any(|s| s.name == "concerto.v1.LearnerService")
        )
    })
}

#[test]
fn health_and_reflection_refuse_bad_input_with_the_right_code() -> Result<()> {
    let _g = serial();
    let dir = scratch("grpc-standard");
    let log = dir.join("learner.log");
    let mut l = start_learner(&dir.join("data"), free_port(), free_port(), 600.0, &log)?;
    let rt = tokio::runtime::Runtime::new()?;
    let mut c = Checks::new("health and reflection");
    rt.block_on(async {
        let r = raw::connect_serving(&l.url, Duration::from_secs(30)).await?;
        let big = Raw::connect_with(&l.url, Duration::from_secs(60)).await?;

        let p = r.unary_bytes(CHECK, raw::garbage()).await;
        c.check(
            raw::is_code(&p, Code::InvalidArgument),
            format!(
                "health Check of bytes that are not protobuf: INVALID_ARGUMENT; got {}",
                raw::outcome(&p)
            ),
        );
        let p = r.unary_bytes(CHECK, Vec::new()).await;
        c.check(
            p.is_ok(),
            format!("health Check of an empty request: OK; got {}", raw::outcome(&p)),
        );
        let p = big.unary_bytes(CHECK, Frame::from(vec![0u8; 65 << 20])).await;
        c.check(
            raw::is_code(&p, Code::ResourceExhausted),
            format!("health Check of 65 MiB: RESOURCE_EXHAUSTED; got {}", raw::outcome(&p)),
        );
        let w = match r.server_stream(WATCH, raw::garbage()).await {
            Ok(mut s) => next(&mut s).await.map(|_| ()),
            Err(e) => Err(e),
        };
        c.check(
            raw::is_code(&w, Code::InvalidArgument),
            format!(
                "health Watch of bytes that are not protobuf: INVALID_ARGUMENT; got {}",
                raw::outcome(&w)
            ),
        );

        for (name, path) in [("v1", REFLECT_V1), ("v1alpha", REFLECT_V1ALPHA)] {
            let (tx, mut s) = match r.open_stream(path).await {
                Ok(x) => x,
                Err(e) => {
                    c.check(false, format!("reflection {name}: open: {}", raw::show(&e)));
                    continue;
                }
            };
            let _ = tx.send(Frame::from(list_services())).await;
            let first = next(&mut s).await;
            c.check(
                matches!(&first, Ok(Some(b)) if lists_learner(b)),
                format!(
                    "reflection {name}: a ListServices request is answered with the services; got {}",
                    raw::outcome(&first.map(|b| b.map(|b| b.len())))
                ),
            );
            let _ = tx.send(Frame::from(raw::garbage())).await;
            let then = next(&mut s).await;
            c.check(
                matches!(&then, Err(s) if s.code() == Code::InvalidArgument),
                format!(
                    "reflection {name}: then bytes that are not protobuf end the stream with INVALID_ARGUMENT; got {}",
                    raw::outcome(&then.map(|b| b.map(|b| b.len())))
                ),
            );

            let (tx, mut s) = match big.open_stream(path).await {
                Ok(x) => x,
                Err(e) => {
                    c.check(
                        e.code() == Code::ResourceExhausted,
                        format!("reflection {name} of 65 MiB: RESOURCE_EXHAUSTED; got {}", raw::show(&e)),
                    );
                    continue;
                }
            };
            let _ = tx.send(Frame::from(vec![0u8; 65 << 20])).await;
            let n = next(&mut s).await;
            c.check(
                matches!(&n, Err(s) if s.code() == Code::ResourceExhausted),
                format!(
                    "reflection {name}: a 65 MiB message ends the stream with RESOURCE_EXHAUSTED; got {}",
                    raw::outcome(&n.map(|b| b.map(|b| b.len())))
                ),
            );
        }
        anyhow::Ok(())
    })?;
    c.check(l.proc.running(), "the learner process is alive");
    c.finish();
    Ok(())
}
