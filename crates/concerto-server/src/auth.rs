//! The learner's side of authentication: every call to the concerto services must carry
//! `authorization: Bearer <token>` when the learner was started with `--token-file`
//! (health and reflection stay open, so probes and `grpcurl list` work without it).

use std::sync::Arc;

use subtle::ConstantTimeEq;
use tonic::service::Interceptor;
use tonic::{Request, Status};

/// Checks the bearer token (constant-time comparison); `None` lets every call through.
#[derive(Clone)]
pub struct RequireToken(Option<Arc<[u8]>>);

impl RequireToken {
    pub fn new(token: Option<String>) -> Self {
        Self(token.map(|t| format!("Bearer {t}").into_bytes().into()))
    }
}

impl Interceptor for RequireToken {
    fn call(&mut self, r: Request<()>) -> Result<Request<()>, Status> {
        let Some(want) = &self.0 else { return Ok(r) };
        match r.metadata().get("authorization") {
            None => Err(Status::unauthenticated(
                "missing `authorization: Bearer <token>` metadata (the learner requires a token: pass --token-file)",
            )),
            Some(v) if bool::from(v.as_bytes().ct_eq(want)) => Ok(r),
            Some(_) => Err(Status::unauthenticated("wrong bearer token")),
        }
    }
}
