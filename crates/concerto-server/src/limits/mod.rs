//! What keeps one client from exhausting the learner for the others, below gRPC:
//!
//! * [`IdleIo`]: a connection from which no byte arrives for the idle timeout is closed (a socket
//!   that never speaks, a peer that vanished without a FIN; a live HTTP/2 peer answers the keep-alive
//!   pings and stays).
//! * [`FrameGuard`] (installed by [`BudgetLayer`]): reads the gRPC framing of every request body as
//!   it arrives. A message longer than the limit is refused with RESOURCE_EXHAUSTED before any of it
//!   is buffered; every other message first takes its length from a learner-wide budget of bytes
//!   being received and decoded, so N clients sending large batches at once wait their turn (HTTP/2
//!   flow control holds them back) instead of being buffered together. tonic reserves a message's
//!   whole length as soon as it sees its header, which is why the header is held back until the
//!   budget grants it.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll, ready};

use bytes::{Buf, Bytes};
use http_body::{Body as HttpBody, Frame};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::Status;
use tonic::body::Body;

mod idle;

pub use idle::IdleIo;

/// The learner-wide budget of request bytes being received, and the largest message.
#[derive(Clone)]
pub struct Budget {
    permits: Arc<Semaphore>,
    max_message: usize,
}

impl Budget {
    /// `bytes` is clamped to at least `max_message` so that every admissible message fits.
    pub fn new(bytes: usize, max_message: usize) -> Self {
        let bytes = bytes.max(max_message).min(u32::MAX as usize);
        Budget {
            permits: Arc::new(Semaphore::new(bytes)),
            max_message,
        }
    }

    /// Permits for a decoded message of `bytes` (clamped so that it always fits); `None` once the
    /// learner is shutting down.
    pub async fn acquire(&self, bytes: usize) -> Option<OwnedSemaphorePermit> {
        let n = bytes.clamp(1, self.max_message) as u32;
        self.permits.clone().acquire_many_owned(n).await.ok()
    }

    #[cfg(test)]
    pub fn available(&self) -> usize {
        self.permits.available_permits()
    }
}

/// Installs a [`FrameGuard`] on every request body.
#[derive(Clone)]
pub struct BudgetLayer(pub Budget);

impl<S> tower_layer::Layer<S> for BudgetLayer {
    type Service = BudgetService<S>;

    fn layer(&self, inner: S) -> Self::Service {
        BudgetService {
            inner,
            budget: self.0.clone(),
        }
    }
}

#[derive(Clone)]
pub struct BudgetService<S> {
    inner: S,
    budget: Budget,
}

impl<S> tower_service::Service<http::Request<Body>> for BudgetService<S>
where
    S: tower_service::Service<http::Request<Body>>,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = S::Future;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<Body>) -> Self::Future {
        let budget = self.budget.clone();
        self.inner
            .call(req.map(|b| Body::new(FrameGuard::new(b, budget))))
    }
}

type Acquire = Pin<Box<dyn Future<Output = Option<OwnedSemaphorePermit>> + Send>>;

enum State {
    /// Collecting the 5-byte header of the next message.
    Header {
        got: usize,
        buf: [u8; 5],
    },
    /// Waiting for the budget to grant the message's length.
    Acquiring {
        header: [u8; 5],
        len: usize,
        wait: Acquire,
    },
    /// Passing on the message's remaining bytes.
    Message {
        left: usize,
    },
    Failed,
}

/// A request body whose gRPC messages are admitted against a [`Budget`] before tonic sees them.
pub struct FrameGuard {
    inner: Body,
    budget: Budget,
    state: State,
    /// Received but not yet passed on.
    pending: Bytes,
    /// The permit of the message being passed on (or just passed: it is released when the next
    /// header arrives or the body ends, i.e. after tonic has decoded it).
    permit: Option<OwnedSemaphorePermit>,
}

impl FrameGuard {
    pub fn new(inner: Body, budget: Budget) -> Self {
        FrameGuard {
            inner,
            budget,
            state: State::Header {
                got: 0,
                buf: [0; 5],
            },
            pending: Bytes::new(),
            permit: None,
        }
    }
}

type BoxError = Box<dyn std::error::Error + Send + Sync>;

fn refuse(s: Status) -> Poll<Option<Result<Frame<Bytes>, BoxError>>> {
    Poll::Ready(Some(Err(Box::new(s))))
}

impl HttpBody for FrameGuard {
    type Data = Bytes;
    type Error = BoxError;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        let this = self.get_mut();
        loop {
            match &mut this.state {
                State::Failed => return Poll::Ready(None),
                State::Message { left } if *left > 0 && !this.pending.is_empty() => {
                    let n = (*left).min(this.pending.len());
                    *left -= n;
                    let out = this.pending.split_to(n);
                    if *left == 0 {
                        this.state = State::Header {
                            got: 0,
                            buf: [0; 5],
                        };
                    }
                    return Poll::Ready(Some(Ok(Frame::data(out))));
                }
                State::Message { left: 0 } => {
                    this.state = State::Header {
                        got: 0,
                        buf: [0; 5],
                    };
                }
                State::Header { got, buf } if !this.pending.is_empty() => {
                    // The previous message is decoded by now: its bytes leave the budget.
                    this.permit = None;
                    let n = (5 - *got).min(this.pending.len());
                    buf[*got..*got + n].copy_from_slice(&this.pending[..n]);
                    this.pending.advance(n);
                    *got += n;
                    if *got == 5 {
                        let header = *buf;
                        let len = u32::from_be_bytes([header[1], header[2], header[3], header[4]])
                            as usize;
                        if len > this.budget.max_message {
                            this.state = State::Failed;
                            return refuse(Status::resource_exhausted(format!(
                                "a message of {len} bytes exceeds the learner's limit of {} bytes; \
                                 send smaller batches",
                                this.budget.max_message
                            )));
                        }
                        let sem = this.budget.permits.clone();
                        let wait: Acquire = Box::pin(async move {
                            sem.acquire_many_owned(len.max(1) as u32).await.ok()
                        });
                        this.state = State::Acquiring { header, len, wait };
                    }
                }
                State::Acquiring { header, len, wait } => {
                    let permit = ready!(wait.as_mut().poll(cx));
                    let Some(permit) = permit else {
                        this.state = State::Failed;
                        return refuse(Status::unavailable("the learner is shutting down"));
                    };
                    this.permit = Some(permit);
                    let out = Bytes::copy_from_slice(&header[..]);
                    this.state = State::Message { left: *len };
                    return Poll::Ready(Some(Ok(Frame::data(out))));
                }
                _ => {
                    // Nothing pending: read on.
                    match ready!(Pin::new(&mut this.inner).poll_frame(cx)) {
                        Some(Ok(frame)) => match frame.into_data() {
                            Ok(d) => this.pending = d,
                            Err(frame) => {
                                this.permit = None;
                                return Poll::Ready(Some(Ok(frame)));
                            }
                        },
                        Some(Err(e)) => return Poll::Ready(Some(Err(Box::new(e)))),
                        None => {
                            this.permit = None;
                            return Poll::Ready(None);
                        }
                    }
                }
            }
        }
    }

    fn is_end_stream(&self) -> bool {
        self.pending.is_empty()
            && !matches!(self.state, State::Acquiring { .. })
            && self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        http_body::SizeHint::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use http_body_util::BodyExt;
    use std::time::Duration;

    fn framed(msgs: &[&[u8]]) -> Vec<u8> {
        let mut out = Vec::new();
        for m in msgs {
            out.push(0);
            out.extend_from_slice(&(m.len() as u32).to_be_bytes());
            out.extend_from_slice(m);
        }
        out
    }

    async fn collect(body: Vec<u8>, chunk: usize, budget: Budget) -> Result<Vec<u8>, String> {
        let chunks: Vec<Result<Frame<Bytes>, std::convert::Infallible>> = body
            .chunks(chunk)
            .map(|c| Ok(Frame::data(Bytes::copy_from_slice(c))))
            .collect();
        let inner = Body::new(http_body_util::StreamBody::new(tokio_stream::iter(chunks)));
        let mut g = FrameGuard::new(inner, budget);
        let mut out = Vec::new();
        while let Some(f) = g.frame().await {
            match f {
                Ok(f) => out.extend_from_slice(&f.into_data().unwrap_or_default()),
                Err(e) => return Err(e.to_string()),
            }
        }
        Ok(out)
    }

    #[tokio::test]
    async fn passes_messages_unchanged_whatever_the_chunking() {
        let body = framed(&[b"hello", b"", &[7u8; 300]]);
        for chunk in [1, 2, 5, 7, 64, 1000] {
            let b = Budget::new(1024, 512);
            assert_eq!(collect(body.clone(), chunk, b.clone()).await.unwrap(), body);
            assert_eq!(b.available(), 1024, "every permit returned (chunk {chunk})");
        }
    }

    #[tokio::test]
    async fn refuses_an_oversize_message_before_buffering_it() {
        let mut body = framed(&[b"ok"]);
        body.extend_from_slice(&[0, 0, 0, 4, 1]); // header of a 1025-byte message, no body
        let e = collect(body, 3, Budget::new(4096, 1024)).await.unwrap_err();
        assert!(e.contains("exceeds the learner's limit of 1024"), "{e}");
    }

    #[tokio::test]
    async fn a_message_waits_for_the_budget() {
        let b = Budget::new(100, 100);
        let held = b.permits.clone().acquire_many_owned(60).await.unwrap();
        let body = framed(&[&[1u8; 50]]);
        let t = tokio::spawn(collect(body.clone(), 8, b.clone()));
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert!(
            !t.is_finished(),
            "50 bytes must wait while only 40 are free"
        );
        drop(held);
        assert_eq!(t.await.unwrap().unwrap(), body);
    }
}
