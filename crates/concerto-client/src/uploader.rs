//! Transition upload with acknowledgement and resend.
//!
//! Batches are numbered per worker id from the learner's last acknowledged sequence on and kept
//! until acknowledged (an acknowledgement means: in replay and in the learner's write-ahead log).
//! A broken stream, a missing acknowledgement or a restarted learner means: reconnect with
//! jittered exponential backoff, register again to learn what the learner has, drop that, resend
//! the rest in order. The buffer is bounded: when it is full the host's channel fills and the
//! control loop waits between slots (backpressure) — nothing is dropped.

use std::collections::VecDeque;
use std::pin::pin;
use std::time::{Duration, Instant};

use concerto_proto::v1;
use concerto_rollout::Transition;
use serde::Serialize;
use tokio::sync::mpsc;

use crate::{ClientError, Connector, LearnerClient, Registration, backoff};

/// One batch from the control loop: transitions all chosen by one policy version.
#[derive(Clone, Debug)]
pub struct Batch {
    pub transitions: Vec<Transition>,
    pub policy_version: u64,
    /// The host's running average cost (eq 99), shown per worker on the learner's metrics.
    pub avg_reward: f64,
    pub env_steps: u64,
}

/// Bounds of the upload.
#[derive(Clone, Debug)]
pub struct UploadConfig {
    /// Unacknowledged batches kept for resending; beyond it the host's channel fills.
    pub buffer_batches: usize,
    /// Unacknowledged batches in flight while connected (paces the host to the learner).
    pub max_in_flight: usize,
    /// How long to wait for the next acknowledgement before reconnecting.
    pub ack_deadline: Duration,
    /// How long a stop may spend flushing what is unacknowledged.
    pub flush: Duration,
}

impl Default for UploadConfig {
    fn default() -> Self {
        Self {
            buffer_batches: 1024,
            max_in_flight: 4,
            ack_deadline: Duration::from_secs(30),
            flush: Duration::from_secs(5),
        }
    }
}

/// The upload's counters (the worker writes them to its status file).
#[derive(Debug, Default, Clone, Serialize)]
pub struct UploadStatus {
    /// The learner's count of this worker id's transitions in replay.
    pub acked_transitions: u64,
    pub acked_batches: u64,
    pub last_acked_sequence: u64,
    pub last_sent_sequence: u64,
    pub pending_batches: usize,
    /// Batches the learner refused as invalid (dropped: they would be refused again).
    pub rejected_batches: u64,
    /// Resent batches the learner already had.
    pub duplicate_acks: u64,
    pub reconnects: u64,
    /// Policy version of the newest acknowledged batch.
    pub policy_version: u64,
    pub latest_version_seen: u64,
    /// Over the second half of the acknowledgements: the largest (latest − version that produced the batch).
    pub max_version_lag: u64,
    pub env_steps: u64,
}

/// How one connected phase ended.
enum Phase {
    /// Everything sent and acknowledged, and the host closed its channel.
    Done,
    /// The connection broke or stalled: reconnect.
    Reconnect,
    /// The stop signal came.
    Stopped,
}

/// One worker id's upload to one experiment.
pub struct Uploader {
    connector: Connector,
    client: LearnerClient,
    experiment: String,
    worker_id: u32,
    cfg: UploadConfig,
    pending: VecDeque<v1::TransitionBatch>,
    next_seq: u64,
    status: UploadStatus,
    lags: Vec<u64>,
    attempt: u32,
    host_done: bool,
}

impl Uploader {
    /// Continue after `reg` (the worker id's registration on `client`).
    pub fn new(
        connector: Connector,
        client: LearnerClient,
        reg: &Registration,
        experiment: impl Into<String>,
        worker_id: u32,
        cfg: UploadConfig,
    ) -> Self {
        Self {
            connector,
            client,
            experiment: experiment.into(),
            worker_id,
            cfg,
            pending: VecDeque::new(),
            next_seq: reg.last_sequence + 1,
            status: UploadStatus {
                acked_transitions: reg.accepted_transitions,
                last_acked_sequence: reg.last_sequence,
                last_sent_sequence: reg.last_sequence,
                ..Default::default()
            },
            lags: Vec::new(),
            attempt: 0,
            host_done: false,
        }
    }

    pub fn status(&self) -> &UploadStatus {
        &self.status
    }

    /// The current connection (after a reconnect, the new one).
    pub fn client(&self) -> &LearnerClient {
        &self.client
    }

    /// Upload until the host closes `batches` and every batch is acknowledged, or until `stop`
    /// resolves (then flush for at most [`UploadConfig::flush`]). `on_ack(status, latest)` runs
    /// after every acknowledgement with the learner's latest policy version. Returns an error
    /// only for a permanent refusal on reconnect (e.g. the token was revoked).
    pub async fn run(
        &mut self,
        batches: &mut mpsc::Receiver<Batch>,
        stop: impl Future<Output = ()>,
        mut on_ack: impl FnMut(&UploadStatus, u64),
    ) -> Result<(), ClientError> {
        let mut stop = pin!(stop);
        let mut first = true;
        loop {
            if !first && !self.reconnect(batches, &mut stop).await? {
                break;
            }
            first = false;
            match self.connected(batches, &mut stop, &mut on_ack).await {
                Phase::Done | Phase::Stopped => break,
                Phase::Reconnect => {}
            }
        }
        self.status.pending_batches = self.pending.len();
        Ok(())
    }

    fn enqueue(&mut self, b: Batch) -> v1::TransitionBatch {
        let m = concerto_proto::batch_from_transitions(
            &self.experiment,
            self.worker_id,
            self.next_seq,
            b.policy_version,
            &b.transitions,
            b.avg_reward,
            b.env_steps,
        );
        self.next_seq += 1;
        self.status.last_sent_sequence = m.sequence;
        self.status.env_steps = b.env_steps;
        self.pending.push_back(m.clone());
        m
    }

    /// Wait out the backoff (still taking batches into the bounded buffer), then connect and
    /// register again. `Ok(false)`: stopped meanwhile.
    async fn reconnect(
        &mut self,
        batches: &mut mpsc::Receiver<Batch>,
        stop: &mut std::pin::Pin<&mut impl Future<Output = ()>>,
    ) -> Result<bool, ClientError> {
        loop {
            let until = tokio::time::Instant::now() + backoff(self.attempt);
            loop {
                let can_take = !self.host_done && self.pending.len() < self.cfg.buffer_batches;
                tokio::select! {
                    _ = tokio::time::sleep_until(until) => break,
                    o = batches.recv(), if can_take => match o {
                        Some(b) => { self.enqueue(b); }
                        None => self.host_done = true,
                    },
                    _ = stop.as_mut() => return Ok(false),
                }
            }
            self.attempt += 1;
            self.status.reconnects += 1;
            let c = match self.connector.connect().await {
                Ok(c) => c,
                Err(e) => {
                    tracing::info!("{e}");
                    continue;
                }
            };
            match c.register(&self.experiment, self.worker_id).await {
                Ok(r) => {
                    while self
                        .pending
                        .front()
                        .is_some_and(|b| b.sequence <= r.last_sequence)
                    {
                        self.pending.pop_front();
                    }
                    self.status.acked_transitions = r.accepted_transitions;
                    self.status.last_acked_sequence = r.last_sequence;
                    self.next_seq = self.next_seq.max(r.last_sequence + 1);
                    self.client = c;
                    tracing::info!(resend = self.pending.len(), "reconnected");
                    return Ok(true);
                }
                Err(e) if e.is_permanent() => return Err(e),
                Err(e) => tracing::info!("{e}"),
            }
        }
    }

    /// One push stream: resend what is unacknowledged, then stream new batches and match
    /// acknowledgements to them in order.
    async fn connected(
        &mut self,
        batches: &mut mpsc::Receiver<Batch>,
        stop: &mut std::pin::Pin<&mut impl Future<Output = ()>>,
        on_ack: &mut impl FnMut(&UploadStatus, u64),
    ) -> Phase {
        let mut service = self.client.learner_service();
        let (otx, orx) = mpsc::channel::<v1::TransitionBatch>(64);
        let call = tokio::spawn(async move {
            service
                .push_stream(tokio_stream::wrappers::ReceiverStream::new(orx))
                .await
        });
        let mut in_flight = 0usize;
        for b in self.pending.iter().cloned() {
            if otx.send(b).await.is_err() {
                return Phase::Reconnect;
            }
            in_flight += 1;
        }
        let mut acks = match tokio::time::timeout(self.cfg.ack_deadline, call).await {
            Ok(Ok(Ok(r))) => r.into_inner(),
            Ok(Ok(Err(s))) => {
                tracing::info!("push stream refused: {}", s.message());
                return Phase::Reconnect;
            }
            _ => return Phase::Reconnect,
        };
        loop {
            if self.host_done && self.pending.is_empty() {
                return Phase::Done;
            }
            let window = self.cfg.max_in_flight.max(1).min(self.cfg.buffer_batches);
            let can_take = !self.host_done && self.pending.len() < window;
            let deadline = self.cfg.ack_deadline;
            let ack_wait = async {
                if in_flight == 0 {
                    std::future::pending::<()>().await;
                }
                tokio::time::timeout(deadline, acks.message()).await
            };
            tokio::select! {
                o = batches.recv(), if can_take => match o {
                    Some(b) => {
                        let m = self.enqueue(b);
                        if otx.send(m).await.is_err() { return Phase::Reconnect; }
                        in_flight += 1;
                    }
                    None => self.host_done = true,
                },
                r = ack_wait => match r {
                    Ok(Ok(Some(ack))) => {
                        in_flight = in_flight.saturating_sub(1);
                        if !self.acknowledged(&ack) {
                            return Phase::Reconnect;
                        }
                        on_ack(&self.status, ack.latest_version);
                    }
                    Ok(Ok(None)) => return Phase::Reconnect,
                    Ok(Err(s)) => {
                        if s.code() == tonic::Code::InvalidArgument {
                            // The learner refused the first unacknowledged batch; nothing of it
                            // was stored, and it would be refused again.
                            tracing::error!("batch rejected: {}", s.message());
                            self.pending.pop_front();
                            self.status.rejected_batches += 1;
                        } else {
                            tracing::info!("push stream ended: {}", s.message());
                        }
                        return Phase::Reconnect;
                    }
                    Err(_) => {
                        tracing::info!("no acknowledgement within {deadline:?}; reconnecting");
                        return Phase::Reconnect;
                    }
                },
                _ = stop.as_mut() => {
                    self.flush(batches, &otx, &mut acks).await;
                    return Phase::Stopped;
                }
            }
        }
    }

    /// Book an acknowledgement; `false` if it is not for the oldest unacknowledged batch.
    fn acknowledged(&mut self, ack: &v1::PushAck) -> bool {
        self.attempt = 0;
        let Some(front) = self.pending.front() else {
            return true;
        };
        if front.sequence != ack.sequence {
            tracing::warn!(
                expected = front.sequence,
                got = ack.sequence,
                "out-of-order acknowledgement; reconnecting"
            );
            return false;
        }
        let b = self.pending.pop_front();
        let st = &mut self.status;
        if ack.duplicate {
            st.duplicate_acks += 1;
        }
        st.acked_transitions = ack.worker_accepted_transitions;
        st.acked_batches += 1;
        st.last_acked_sequence = ack.sequence;
        st.latest_version_seen = st.latest_version_seen.max(ack.latest_version);
        if let Some(b) = b {
            st.policy_version = b.policy_version;
            if b.policy_version > 0 {
                self.lags
                    .push(ack.latest_version.saturating_sub(b.policy_version));
            }
        }
        st.pending_batches = self.pending.len();
        st.max_version_lag = self.lags[self.lags.len() / 2..]
            .iter()
            .copied()
            .max()
            .unwrap_or(0);
        true
    }

    /// On stop: send what the host still hands over and wait for acknowledgements, bounded.
    async fn flush(
        &mut self,
        batches: &mut mpsc::Receiver<Batch>,
        otx: &mpsc::Sender<v1::TransitionBatch>,
        acks: &mut tonic::Streaming<v1::PushAck>,
    ) {
        tracing::info!("stopping: flushing");
        let deadline = Instant::now() + self.cfg.flush;
        while let Ok(Some(b)) = tokio::time::timeout_at(deadline.into(), batches.recv()).await {
            let m = self.enqueue(b);
            let _ = otx.send(m).await;
        }
        while !self.pending.is_empty() && Instant::now() < deadline {
            match tokio::time::timeout_at(deadline.into(), acks.message()).await {
                Ok(Ok(Some(ack))) => {
                    if self
                        .pending
                        .front()
                        .is_some_and(|f| f.sequence == ack.sequence)
                    {
                        self.pending.pop_front();
                    }
                    self.status.acked_transitions = ack.worker_accepted_transitions;
                    self.status.last_acked_sequence = ack.sequence;
                }
                _ => break,
            }
        }
    }
}
