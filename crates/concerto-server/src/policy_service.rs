//! `concerto.v1.PolicyService`: the latest version, a version's weights (flat, or as an ONNX model)
//! in chunks, a watch.

use std::sync::Arc;

use concerto_proto::v1;
use concerto_proto::v1::policy_service_server::PolicyService;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};

use super::BoxStream;
use super::registry::Registry;

/// Floats per policy chunk (256 KiB, far under the 4 MiB message limit).
const CHUNK_FLOATS: usize = 65_536;
/// Bytes per chunk of an ONNX model (the same 256 KiB).
const CHUNK_BYTES: usize = 4 * CHUNK_FLOATS;

pub struct Policies(pub Arc<Registry>);

/// `data` as chunks of `per` elements: `head` (version, format, lineage) with `total` and `offset`
/// in elements, the lineage in the first chunk only, and each part put in place by `fill`.
fn chunked<T: Clone>(
    data: &[T],
    per: usize,
    head: v1::PolicyChunk,
    fill: impl Fn(&mut v1::PolicyChunk, Vec<T>),
) -> Vec<Result<v1::PolicyChunk, Status>> {
    data.chunks(per)
        .enumerate()
        .map(|(i, part)| {
            let mut c = v1::PolicyChunk {
                total: data.len() as u64,
                offset: (i * per) as u64,
                lineage_json: if i == 0 {
                    head.lineage_json.clone()
                } else {
                    String::new()
                },
                ..head.clone()
            };
            fill(&mut c, part.to_vec());
            Ok(c)
        })
        .collect()
}

#[tonic::async_trait]
impl PolicyService for Policies {
    async fn latest_version(
        &self,
        r: Request<v1::LatestVersionRequest>,
    ) -> Result<Response<v1::LatestVersionResponse>, Status> {
        let exp = self.0.get(&r.get_ref().experiment_id)?;
        Ok(Response::new(v1::LatestVersionResponse {
            version: *exp.version.borrow(),
        }))
    }

    type GetPolicyStream = BoxStream<v1::PolicyChunk>;

    #[tracing::instrument(skip_all, fields(version = r.get_ref().version))]
    async fn get_policy(
        &self,
        r: Request<v1::GetPolicyRequest>,
    ) -> Result<Response<Self::GetPolicyStream>, Status> {
        let req = r.into_inner();
        let format = v1::PolicyFormat::try_from(req.format).map_err(|_| {
            Status::invalid_argument(format!(
                "format {} is not POLICY_FORMAT_FLAT (0) or POLICY_FORMAT_ONNX (1)",
                req.format
            ))
        })?;
        let exp = self.0.get(&req.experiment_id)?;
        let version = if req.version == 0 {
            *exp.version.borrow()
        } else {
            req.version
        };
        if version == 0 {
            return Err(Status::not_found("no policy version published yet"));
        }
        let store = exp.store.clone();
        let (w, lineage) =
            tokio::task::spawn_blocking(move || -> Result<_, concerto_store::StoreError> {
                Ok((
                    store.weights(version)?,
                    store.meta::<serde_json::Value>(version)?,
                ))
            })
            .await
            .map_err(|e| Status::internal(e.to_string()))?
            .map_err(|e| Status::internal(format!("policy store: {e}")))?;
        let w = w.ok_or_else(|| {
            Status::not_found(format!("policy version {version} is not in the store"))
        })?;
        let lineage_json = lineage.map(|l| l.to_string()).unwrap_or_default();
        let head = v1::PolicyChunk {
            version,
            lineage_json: lineage_json.clone(),
            format: format as i32,
            ..Default::default()
        };
        let chunks = match format {
            v1::PolicyFormat::Flat => chunked(&w, CHUNK_FLOATS, head, |c, part| c.weights = part),
            v1::PolicyFormat::Onnx => {
                let meta = [
                    ("experiment_id", exp.id.clone()),
                    ("version", version.to_string()),
                    ("lineage", lineage_json),
                ];
                let model = concerto_onnx::actor_model_bytes(&exp.actor_spec, &w, &meta)
                    .map_err(|e| Status::internal(format!("policy version {version}: {e}")))?;
                chunked(&model, CHUNK_BYTES, head, |c, part| c.model = part)
            }
        };
        Ok(Response::new(Box::pin(tokio_stream::iter(chunks))))
    }

    type WatchPolicyStream = BoxStream<v1::PolicyVersion>;

    async fn watch_policy(
        &self,
        r: Request<v1::WatchPolicyRequest>,
    ) -> Result<Response<Self::WatchPolicyStream>, Status> {
        let req = r.into_inner();
        let exp = self.0.get(&req.experiment_id)?;
        let mut rx = exp.version.clone();
        let (tx, out) = mpsc::channel(4);
        let mut after = req.after_version;
        tokio::spawn(async move {
            loop {
                let v = *rx.borrow_and_update();
                if v > after || (after == 0 && v > 0) {
                    after = v;
                    if tx.send(Ok(v1::PolicyVersion { version: v })).await.is_err() {
                        return;
                    }
                }
                tokio::select! {
                    c = rx.changed() => if c.is_err() { return },
                    _ = tx.closed() => return,
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(out))))
    }
}
