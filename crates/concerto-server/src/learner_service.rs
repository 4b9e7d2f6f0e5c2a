//! `concerto.v1.LearnerService`: register a worker, take its batches (unary or on a stream). Every
//! batch goes to its experiment's thread (`core/`); an acknowledgement means it is in replay and
//! in the write-ahead log, and visible to GetExperiment.

use std::sync::Arc;
use std::time::{Duration, Instant};

use concerto_proto::v1;
use concerto_proto::v1::learner_service_server::LearnerService;
use tokio::sync::{OwnedSemaphorePermit, mpsc, oneshot};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

use super::BoxStream;
use super::core::{Cmd, Experiment, IngestReply};
use super::limits::Budget;
use super::registry::{Registry, identity_status, session_status};
use concerto_farm::Who;

/// How long a handler waits for an experiment thread before answering UNAVAILABLE.
const CORE_DEADLINE: Duration = Duration::from_secs(30);
/// Batches of one push stream in flight at the experiment thread.
const PIPELINE: usize = 4;
/// Distinct worker leases one push stream may carry (a worker's stream carries one).
const MAX_STREAM_LEASES: usize = 16;

pub struct Learners {
    pub registry: Arc<Registry>,
    pub budget: Budget,
    /// A push stream with no batch for this long is ended (DEADLINE_EXCEEDED).
    pub stream_idle: Duration,
}

type Reply = Result<v1::PushAck, Status>;

/// The experiment thread's answer as a status; `None`: the thread dropped the batch.
fn answer(exp: &Experiment, r: Option<IngestReply>) -> Reply {
    match r {
        Some(r) => r.map_err(|e| session_status(&e)),
        None => Err(match exp.failure() {
            Some(f) => {
                Status::failed_precondition(format!("experiment `{}` has failed: {f}", exp.id))
            }
            None => Status::unavailable("the experiment is shutting down; resend"),
        }),
    }
}

/// Give a batch to the experiment thread; its reply arrives on `reply`.
async fn hand_over(
    exp: &Experiment,
    b: v1::TransitionBatch,
    permit: Option<OwnedSemaphorePermit>,
    reply: oneshot::Sender<IngestReply>,
) -> Result<(), Status> {
    match tokio::time::timeout(CORE_DEADLINE, exp.tx.reserve()).await {
        Ok(Ok(slot)) => {
            slot.send(Cmd::Ingest(Box::new(b), permit, reply));
            Ok(())
        }
        Ok(Err(_)) => Err(answer(exp, None)
            .err()
            .unwrap_or_else(|| Status::unavailable("shutting down"))),
        Err(_) => Err(Status::unavailable(
            "learner busy: batch not taken within 30 s; resend",
        )),
    }
}

/// Refuse a batch whose lease this learner did not issue for its worker id, or that another
/// process holds now (nothing of it is stored).
fn check_lease(exp: &Experiment, b: &v1::TransitionBatch) -> Result<(), Status> {
    exp.identities()
        .check(b.worker_id, b.lease, Instant::now())
        .map_err(|e| identity_status(&e))
}

/// Counts one push stream on a worker's lease while it lives: its end (the peer died, the
/// connection dropped) frees the lease at once.
struct StreamLease {
    exp: Arc<Experiment>,
    worker: u32,
    lease: u64,
}

impl Drop for StreamLease {
    fn drop(&mut self) {
        self.exp.identities().stream_closed(self.worker, self.lease);
    }
}

#[tonic::async_trait]
impl LearnerService for Learners {
    #[tracing::instrument(skip_all, fields(worker = r.get_ref().worker_id))]
    async fn register(
        &self,
        r: Request<v1::RegisterRequest>,
    ) -> Result<Response<v1::RegisterResponse>, Status> {
        let req = r.into_inner();
        let exp = self.registry.get(&req.experiment_id)?;
        let status = exp.status();
        let who = if req.worker_name.is_empty() {
            Who::Fixed(req.worker_id)
        } else {
            Who::Named(&req.worker_name)
        };
        let g = exp
            .identities()
            .register(
                who,
                req.lease,
                |id| status.ledger.workers.contains_key(&id),
                Instant::now(),
            )
            .map_err(|e| identity_status(&e))?;
        let e = status.ledger.entry(g.worker_id);
        tracing::info!(experiment = %exp.id, worker = g.worker_id, named = !req.worker_name.is_empty(), last_sequence = e.last_sequence, "worker registered");
        Ok(Response::new(v1::RegisterResponse {
            worker_id: g.worker_id,
            lease: g.lease,
            run_config_json: exp.run_config_json.clone(),
            actor_spec_json: exp.actor_spec_json.clone(),
            obs_dim: exp.obs_dim as u32,
            act_dim: 4,
            last_sequence: e.last_sequence,
            accepted_transitions: e.accepted,
            latest_version: *exp.version.borrow(),
            condition: exp.run.spec.condition.to_string(),
            finished: status.finished,
            spec: Some(concerto_wire::to_proto(&exp.run.spec)),
            observation: Some(concerto_wire::observation_proto(&exp.run.host_contract())),
            env_steps: status.reports.get(&g.worker_id).map_or(0, |r| r.env_steps),
        }))
    }

    #[tracing::instrument(skip_all, fields(worker = r.get_ref().worker_id, seq = r.get_ref().sequence))]
    async fn push(&self, r: Request<v1::TransitionBatch>) -> Result<Response<v1::PushAck>, Status> {
        let b = r.into_inner();
        let exp = self.registry.get(&b.experiment_id)?;
        check_lease(&exp, &b)?;
        let (worker, lease) = (b.worker_id, b.lease);
        // The decoded batch stays in the decode budget until its thread has stored it.
        let permit = self
            .budget
            .acquire(prost::Message::encoded_len(&b))
            .await
            .ok_or_else(|| Status::unavailable("the learner is shutting down"))?;
        let (tx, rx) = oneshot::channel();
        hand_over(&exp, b, Some(permit), tx).await?;
        let r = tokio::time::timeout(CORE_DEADLINE, rx).await.map_err(|_| {
            Status::unavailable("learner busy: batch not stored within 30 s; resend")
        })?;
        let ack = answer(&exp, r.ok())?;
        // Only a batch that was taken holds the lease: a refused one takes none.
        if let Err(e) = exp.identities().touch(worker, lease, Instant::now()) {
            tracing::warn!(experiment = %exp.id, worker, "lease not recorded: {e}");
        }
        Ok(Response::new(ack))
    }

    type PushStreamStream = BoxStream<v1::PushAck>;

    #[tracing::instrument(skip_all)]
    async fn push_stream(
        &self,
        r: Request<Streaming<v1::TransitionBatch>>,
    ) -> Result<Response<Self::PushStreamStream>, Status> {
        let mut inbound = r.into_inner();
        let registry = self.registry.clone();
        let idle = self.stream_idle;
        let (tx, rx) = mpsc::channel::<Reply>(64);
        // Up to PIPELINE batches of one stream are with the experiment thread at once, so decoding
        // the next batch overlaps with storing this one; answers leave in arrival order, and the
        // first error is the stream's last message (a stream never ends OK after an error).
        type Pending = (Arc<Experiment>, oneshot::Receiver<IngestReply>);
        let (pending_tx, mut pending_rx) = mpsc::channel::<Result<Pending, Status>>(PIPELINE);
        tokio::spawn(async move {
            let mut exp: Option<Arc<Experiment>> = None;
            // The leases this stream holds, freed when the task ends (however it ends).
            let mut held: Vec<StreamLease> = Vec::new();
            loop {
                let msg = match tokio::time::timeout(idle, inbound.message()).await {
                    Ok(Ok(Some(m))) => m,
                    Ok(Ok(None)) => return,
                    Ok(Err(s)) => {
                        let _ = pending_tx.send(Err(s)).await;
                        return;
                    }
                    Err(_) => {
                        let _ = pending_tx
                            .send(Err(Status::deadline_exceeded(format!(
                                "no batch for {} s; stream closed",
                                idle.as_secs()
                            ))))
                            .await;
                        return;
                    }
                };
                let e = match &exp {
                    Some(e) if e.id == msg.experiment_id => Ok(e.clone()),
                    _ => registry
                        .get(&msg.experiment_id)
                        .map_err(Status::from)
                        .inspect(|e| exp = Some(e.clone())),
                };
                let e = match e {
                    Ok(e) => e,
                    Err(s) => {
                        let _ = pending_tx.send(Err(s)).await;
                        return;
                    }
                };
                // A stream's lease is recorded with its first batch; a refused batch ends the
                // stream, and the stream's end frees the lease.
                let admitted = e
                    .identities()
                    .admit(msg.worker_id, msg.lease, Instant::now())
                    .map_err(|e| identity_status(&e));
                if let Err(s) = admitted {
                    let _ = pending_tx.send(Err(s)).await;
                    return;
                }
                let known = held.iter().any(|h| {
                    h.worker == msg.worker_id && h.lease == msg.lease && Arc::ptr_eq(&h.exp, &e)
                });
                if msg.lease != 0 && !known {
                    if held.len() >= MAX_STREAM_LEASES {
                        let _ = pending_tx
                            .send(Err(Status::invalid_argument(format!(
                                "a push stream carries the leases of at most {MAX_STREAM_LEASES} workers"
                            ))))
                            .await;
                        return;
                    }
                    e.identities().stream_opened(msg.worker_id, msg.lease);
                    held.push(StreamLease {
                        exp: e.clone(),
                        worker: msg.worker_id,
                        lease: msg.lease,
                    });
                }
                let (reply_tx, reply_rx) = oneshot::channel();
                if let Err(s) = hand_over(&e, msg, None, reply_tx).await {
                    let _ = pending_tx.send(Err(s)).await;
                    return;
                }
                if pending_tx.send(Ok((e, reply_rx))).await.is_err() {
                    return;
                }
            }
        });
        tokio::spawn(async move {
            while let Some(p) = pending_rx.recv().await {
                let r = match p {
                    Err(s) => Err(s),
                    Ok((exp, reply)) => match tokio::time::timeout(CORE_DEADLINE, reply).await {
                        Ok(r) => answer(&exp, r.ok()),
                        Err(_) => Err(Status::unavailable(
                            "learner busy: batch not stored within 30 s; resend",
                        )),
                    },
                };
                let fatal = r.is_err();
                if tx.send(r).await.is_err() || fatal {
                    return;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }
}
