//! gRPC's own services on the learner, `grpc.health.v1` and server reflection (v1 and v1alpha),
//! answering bad input as every concerto service does: a message that does not decode is
//! INVALID_ARGUMENT (tonic-prost calls it INTERNAL), one over the size limit RESOURCE_EXHAUSTED
//! (the budget layer's answer, which reflection used to swallow).
//!
//! tonic-health and tonic-reflection do the work; only the decoding is ours. The servers here are
//! generated from the same .proto files with the strict codec (concerto-proto's `standard`
//! module). Health hands each request to tonic-health's service. Reflection's library service
//! ends its stream OK, with no reply, on any inbound error, and its type cannot be named; so each
//! reflection stream is relayed in process: its good messages go through tonic-reflection's
//! generated client into the library's server (a tower service, no socket), its replies come back,
//! and the first inbound error is the stream's last message.

use std::convert::Infallible;
use std::future::Future;
use std::pin::Pin;

use concerto_proto::standard::{health, reflection_v1, reflection_v1alpha};
use tokio::sync::{mpsc, oneshot};
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tonic::body::Body;
use tonic::{Request, Response, Status, Streaming};
use tonic_health::pb::health_server::Health as _;
use tonic_health::pb::{HealthCheckRequest, HealthCheckResponse};
use tonic_health::server::{HealthReporter, HealthService};
use tonic_reflection::pb::{v1, v1alpha};

/// `grpc.health.v1.Health`, reporting what `reporter` is told.
pub fn health(reporter: HealthReporter) -> health::health_server::HealthServer<StrictHealth> {
    health::health_server::HealthServer::new(StrictHealth(HealthService::from_health_reporter(
        reporter,
    )))
}

pub struct StrictHealth(HealthService);

#[tonic::async_trait]
impl health::health_server::Health for StrictHealth {
    async fn check(
        &self,
        r: Request<HealthCheckRequest>,
    ) -> Result<Response<HealthCheckResponse>, Status> {
        self.0.check(r).await
    }

    type WatchStream = <HealthService as tonic_health::pb::health_server::Health>::WatchStream;

    async fn watch(
        &self,
        r: Request<HealthCheckRequest>,
    ) -> Result<Response<Self::WatchStream>, Status> {
        self.0.watch(r).await
    }
}

type Replies<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

/// Hand `inbound`'s messages to `serve` until its first error; its replies, then that error.
async fn relay<Req, Resp, Fut>(
    mut inbound: Streaming<Req>,
    serve: impl FnOnce(ReceiverStream<Req>) -> Fut,
) -> Result<Response<Replies<Resp>>, Status>
where
    Req: Send + 'static,
    Resp: Send + 'static,
    Fut: Future<Output = Result<Response<Streaming<Resp>>, Status>>,
{
    let (good, good_rx) = mpsc::channel::<Req>(1);
    let (failed, failure) = oneshot::channel::<Status>();
    tokio::spawn(async move {
        while let Some(m) = inbound.next().await {
            match m {
                Ok(m) => {
                    if good.send(m).await.is_err() {
                        return;
                    }
                }
                Err(s) => {
                    // Dropping `good` ends the library's inbound after what it was given.
                    let _ = failed.send(s);
                    return;
                }
            }
        }
    });
    let mut replies = serve(ReceiverStream::new(good_rx)).await?.into_inner();
    let (out, out_rx) = mpsc::channel::<Result<Resp, Status>>(1);
    tokio::spawn(async move {
        while let Some(r) = replies.next().await {
            let fatal = r.is_err();
            if out.send(r).await.is_err() || fatal {
                return;
            }
        }
        if let Ok(s) = failure.await {
            let _ = out.send(Err(s)).await;
        }
    });
    Ok(Response::new(Box::pin(ReceiverStream::new(out_rx))))
}

/// The library's reflection server, called in process.
pub trait Library:
    tower_service::Service<
        http::Request<Body>,
        Response = http::Response<Body>,
        Error = Infallible,
        Future: Send,
    > + Clone
    + Send
    + Sync
    + 'static
{
}

impl<S> Library for S where
    S: tower_service::Service<
            http::Request<Body>,
            Response = http::Response<Body>,
            Error = Infallible,
            Future: Send,
        > + Clone
        + Send
        + Sync
        + 'static
{
}

/// A reflection server (`$server`, generated with the strict codec) over tonic-reflection's server
/// of the same version, whose messages (`$pb`) it shares.
macro_rules! strict_reflection {
    ($name:ident, $server:ident, $pb:ident) => {
        pub struct $name<S>(pub S);

        #[tonic::async_trait]
        impl<S: Library> $server::server_reflection_server::ServerReflection for $name<S> {
            type ServerReflectionInfoStream = Replies<$pb::ServerReflectionResponse>;

            async fn server_reflection_info(
                &self,
                r: Request<Streaming<$pb::ServerReflectionRequest>>,
            ) -> Result<Response<Self::ServerReflectionInfoStream>, Status> {
                let lib = self.0.clone();
                relay(r.into_inner(), |good| async move {
                    $pb::server_reflection_client::ServerReflectionClient::new(lib)
                        .server_reflection_info(good)
                        .await
                })
                .await
            }
        }
    };
}

strict_reflection!(StrictReflectionV1, reflection_v1, v1);
strict_reflection!(StrictReflectionV1alpha, reflection_v1alpha, v1alpha);

/// The two reflection servers over `descriptors` (encoded `FileDescriptorSet`s).
pub fn reflection(
    descriptors: &[&'static [u8]],
) -> Result<
    (
        reflection_v1::server_reflection_server::ServerReflectionServer<
            StrictReflectionV1<impl Library>,
        >,
        reflection_v1alpha::server_reflection_server::ServerReflectionServer<
            StrictReflectionV1alpha<impl Library>,
        >,
    ),
    tonic_reflection::server::Error,
> {
    let builder = || {
        descriptors
            .iter()
            .fold(tonic_reflection::server::Builder::configure(), |b, d| {
                b.register_encoded_file_descriptor_set(d)
            })
    };
    Ok((
        reflection_v1::server_reflection_server::ServerReflectionServer::new(StrictReflectionV1(
            builder().build_v1()?,
        )),
        reflection_v1alpha::server_reflection_server::ServerReflectionServer::new(
            StrictReflectionV1alpha(builder().build_v1alpha()?),
        ),
    ))
}
