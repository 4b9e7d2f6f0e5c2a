//! Transition upload with acknowledgement and resend.
//!
//! Batches are numbered per worker id from the learner's last acknowledged sequence on and kept
//! until acknowledged (an acknowledgement means: in replay and in the learner's write-ahead log).
//! A broken stream, a missing acknowledgement or a restarted learner means: reconnect with
//! jittered exponential backoff, register again to learn what the learner has, drop that, resend
//! the rest in order. The buffer is bounded (`buffer_batches`), and what happens when it is full
//! is the host's choice ([`Surplus`]): by default the uploader keeps taking what the host hands
//! over and drops the oldest batch it never sent on any stream, counted in
//! [`UploadStatus::dropped_transitions`] — a real bench never waits for the learner; with
//! [`Surplus::Wait`] it stops taking, the host's channel fills and the control loop waits
//! (backpressure, for simulated benches). A batch that was sent is never dropped (the learner may
//! have stored it), nor an acknowledged one. Everything else the uploader keeps over an unbounded
//! run is bounded too (the version-lag record is a fixed-size window), and sequence numbers end
//! at `u64::MAX` with [`ClientError::SequenceExhausted`] instead of wrapping.
//!
//! The counts add up, per process: `handed_over = acked + pending + dropped + rejected +
//! unwanted` (all in transitions; [`UploadStatus`]).

use std::pin::pin;
use std::time::{Duration, Instant};

pub use concerto_policy::Batch;
use concerto_proto::v1;
use serde::Serialize;
use tokio::sync::mpsc;

use crate::error::is_permanent_code;
use crate::held::Held;
use crate::lag::LagWindow;
use crate::sequence::Sequencer;
use crate::{ClientError, Connector, LearnerClient, Registration, WorkerIdentity, backoff};

/// What the upload does with a batch the full buffer has no room for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Surplus {
    /// Keep taking what the host hands over; drop the oldest batch never sent on any stream
    /// (counted). The host's hand-over never waits: a real bench.
    #[default]
    DropOldest,
    /// Stop taking: the host's channel fills and its hand-over waits until the learner catches
    /// up (a simulated bench, whose time can wait).
    Wait,
}

/// Bounds of the upload.
#[derive(Clone, Debug)]
pub struct UploadConfig {
    /// Unacknowledged batches kept for resending; beyond it [`UploadConfig::surplus`] decides.
    pub buffer_batches: usize,
    pub surplus: Surplus,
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
            surplus: Surplus::DropOldest,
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
    /// Transitions of the pending batches (held, not yet acknowledged).
    pub pending_transitions: u64,
    /// Pending batches ÷ `buffer_batches`.
    pub buffer_fill: f64,
    /// Transitions the host handed over in batches (this process).
    pub handed_over_transitions: u64,
    /// Transitions of this process's batches the learner acknowledged (a duplicate answer
    /// included: the learner had the batch).
    pub acked_transitions_this_run: u64,
    /// Batches and transitions dropped by [`Surplus::DropOldest`] (never sent).
    pub dropped_batches: u64,
    pub dropped_transitions: u64,
    /// Transitions of batches the learner refused as invalid.
    pub rejected_transitions: u64,
    /// Transitions still held when the learner said the experiment was finished.
    pub unwanted_transitions: u64,
    /// Batches the learner refused as invalid (dropped: they would be refused again).
    pub rejected_batches: u64,
    /// Resent batches the learner already had.
    pub duplicate_acks: u64,
    pub reconnects: u64,
    /// Policy version of the newest acknowledged batch.
    pub policy_version: u64,
    pub latest_version_seen: u64,
    /// The largest (latest − version that produced the batch) over the second half of the
    /// acknowledgements, but at most over the last 1024 (a bounded record: `lag.rs`).
    pub max_version_lag: u64,
    pub env_steps: u64,
    /// The learner said the experiment reached its `max_env_steps`: the upload ended there and
    /// what was still unacknowledged is not wanted (it would be refused).
    pub experiment_finished: bool,
}

/// How one connected phase ended.
enum Phase {
    /// Everything sent and acknowledged, and the host closed its channel.
    Done,
    /// The connection broke or stalled: reconnect.
    Reconnect,
    /// The stop signal came.
    Stopped,
    /// A permanent error: uploading further cannot succeed.
    Failed(ClientError),
}

/// One worker's upload to one experiment.
pub struct Uploader {
    connector: Connector,
    client: LearnerClient,
    experiment: String,
    who: WorkerIdentity,
    worker_id: u32,
    lease: u64,
    cfg: UploadConfig,
    pending: Held,
    seq: Sequencer,
    status: UploadStatus,
    lags: LagWindow,
    attempt: u32,
    host_done: bool,
    /// The status as it changes, for a host that reports while the upload runs.
    status_tx: tokio::sync::watch::Sender<UploadStatus>,
    /// The learner's count of this worker id's env steps when this process registered first:
    /// the host's own count (from 0) is sent on top of it, so a restarted host continues the
    /// experiment's count (fixed for the process: a reconnect's registration does not move it).
    env_steps_base: u64,
}

impl Uploader {
    /// Continue after `reg` (`who`'s registration on `client`).
    pub fn new(
        connector: Connector,
        client: LearnerClient,
        reg: &Registration,
        experiment: impl Into<String>,
        who: WorkerIdentity,
        cfg: UploadConfig,
    ) -> Self {
        let status = UploadStatus {
            acked_transitions: reg.accepted_transitions,
            last_acked_sequence: reg.last_sequence,
            last_sent_sequence: reg.last_sequence,
            ..Default::default()
        };
        Self {
            connector,
            client,
            experiment: experiment.into(),
            who,
            worker_id: reg.worker_id,
            lease: reg.lease,
            env_steps_base: reg.env_steps,
            cfg,
            pending: Held::default(),
            seq: Sequencer::after(reg.worker_id, reg.last_sequence),
            status_tx: tokio::sync::watch::Sender::new(status.clone()),
            status,
            lags: LagWindow::default(),
            attempt: 0,
            host_done: false,
        }
    }

    /// The status, updated whenever a batch is taken, dropped or acknowledged.
    pub fn watch_status(&self) -> tokio::sync::watch::Receiver<UploadStatus> {
        self.status_tx.subscribe()
    }

    pub fn status(&self) -> &UploadStatus {
        &self.status
    }

    /// The current connection (after a reconnect, the new one).
    pub fn client(&self) -> &LearnerClient {
        &self.client
    }

    /// Upload until the host closes `batches` and every batch is acknowledged, until an
    /// acknowledgement says the experiment is finished ([`UploadStatus::experiment_finished`]; the
    /// host should stop then), or until `stop` resolves (then flush for at most
    /// [`UploadConfig::flush`]). `on_ack(status, latest)` runs
    /// after every acknowledgement with the learner's latest policy version. Returns an error
    /// only for a permanent one ([`ClientError::is_permanent`]): a refusal on reconnect or on the
    /// stream (e.g. the token was revoked) other than a rejected batch (`INVALID_ARGUMENT`: that
    /// batch is dropped and counted), or exhausted sequence numbers. Batches still unacknowledged
    /// then stay in [`UploadStatus::pending_batches`].
    pub async fn run(
        &mut self,
        batches: &mut mpsc::Receiver<Batch>,
        stop: impl Future<Output = ()>,
        mut on_ack: impl FnMut(&UploadStatus, u64),
    ) -> Result<(), ClientError> {
        let mut stop = pin!(stop);
        let mut first = true;
        let r = loop {
            if !first {
                match self.reconnect(batches, &mut stop).await {
                    Ok(true) => {}
                    Ok(false) => break Ok(()),
                    Err(e) => break Err(e),
                }
            }
            first = false;
            match self.connected(batches, &mut stop, &mut on_ack).await {
                Phase::Done | Phase::Stopped => break Ok(()),
                Phase::Reconnect => {}
                Phase::Failed(e) => break Err(e),
            }
        };
        self.sync_buffer();
        r
    }

    fn sync_buffer(&mut self) {
        let st = &mut self.status;
        st.pending_batches = self.pending.len();
        st.pending_transitions = self.pending.transitions();
        st.buffer_fill = self.pending.len() as f64 / self.cfg.buffer_batches.max(1) as f64;
        self.status_tx.send_replace(st.clone());
    }

    /// Whether the upload takes the host's next batch now (`room`: the bound that applies).
    fn takes(&self, room: usize) -> bool {
        !self.host_done && (self.cfg.surplus == Surplus::DropOldest || self.pending.len() < room)
    }

    /// Number `b` and keep it until acknowledged; past `buffer_batches`, drop the oldest batch
    /// never sent ([`Surplus::DropOldest`]). The message to send, unless it was the one dropped.
    fn enqueue(&mut self, b: Batch) -> Result<Option<v1::TransitionBatch>, ClientError> {
        let sequence = self.seq.next()?;
        let mut m = concerto_proto::batch_message(&self.experiment, self.worker_id, sequence, &b);
        m.lease = self.lease;
        m.env_steps = m.env_steps.saturating_add(self.env_steps_base);
        self.status.last_sent_sequence = m.sequence;
        self.status.env_steps = b.env_steps;
        self.status.handed_over_transitions += u64::from(m.count);
        self.pending.push(m.clone());
        while self.pending.len() > self.cfg.buffer_batches.max(1) {
            let Some(n) = self.pending.drop_oldest_unsent() else {
                break;
            };
            self.status.dropped_batches += 1;
            self.status.dropped_transitions += n;
        }
        self.sync_buffer();
        let kept = self.pending.back().map(|b| b.sequence) == Some(m.sequence);
        Ok(kept.then_some(m))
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
                let can_take = self.takes(self.cfg.buffer_batches);
                tokio::select! {
                    _ = tokio::time::sleep_until(until) => break,
                    o = batches.recv(), if can_take => match o {
                        Some(b) => { self.enqueue(b)?; }
                        None => self.host_done = true,
                    },
                    _ = stop.as_mut() => return Ok(false),
                }
            }
            self.attempt += 1;
            self.status.reconnects += 1;
            // A learner that accepts connections but does not answer holds a connect or a
            // registration until its deadline: a stop must not wait for that.
            let c = tokio::select! {
                c = self.connector.connect() => c,
                _ = stop.as_mut() => return Ok(false),
            };
            let c = match c {
                Ok(c) => c,
                Err(e) => {
                    tracing::info!("{e}");
                    continue;
                }
            };
            let registered = tokio::select! {
                r = c.register(&self.experiment, &self.who, self.lease) => r,
                _ = stop.as_mut() => return Ok(false),
            };
            match registered {
                Ok(r) if r.worker_id != self.worker_id => {
                    // The learner lost the name's id (its data directory was replaced): the
                    // numbering of this upload no longer matches anything there.
                    return Err(ClientError::Protocol(format!(
                        "{} was worker id {}, the learner now answers {}",
                        self.who, self.worker_id, r.worker_id
                    )));
                }
                Ok(r) if r.finished => {
                    tracing::info!("the experiment is finished");
                    self.status.experiment_finished = true;
                    self.status.unwanted_transitions += self.pending.clear();
                    self.client = c;
                    return Ok(false);
                }
                Ok(r) => {
                    if r.lease != self.lease {
                        self.lease = r.lease;
                        self.pending.set_lease(r.lease);
                    }
                    while self
                        .pending
                        .front()
                        .is_some_and(|b| b.sequence <= r.last_sequence)
                    {
                        // Stored before the connection broke: acknowledged now.
                        if let Some(b) = self.pending.pop_front() {
                            self.status.acked_transitions_this_run += u64::from(b.count);
                        }
                    }
                    self.sync_buffer();
                    self.status.acked_transitions = r.accepted_transitions;
                    self.status.last_acked_sequence = r.last_sequence;
                    self.seq.skip_past(r.last_sequence);
                    self.client = c;
                    tracing::info!(resend = self.pending.len(), "reconnected");
                    return Ok(true);
                }
                Err(e) if e.is_permanent() => return Err(e),
                Err(e) => tracing::info!("{e}"),
            }
        }
    }

    /// One push stream: (re)send what is unacknowledged and new batches in order, at most the
    /// in-flight window at a time, and match acknowledgements to them in order. A stop, even
    /// while the stream is still opening, leaves [`UploadConfig::flush`] for the rest.
    async fn connected(
        &mut self,
        batches: &mut mpsc::Receiver<Batch>,
        stop: &mut std::pin::Pin<&mut impl Future<Output = ()>>,
        on_ack: &mut impl FnMut(&UploadStatus, u64),
    ) -> Phase {
        let mut service = self.client.learner_service();
        let (otx, orx) = mpsc::channel::<v1::TransitionBatch>(64);
        let mut call = tokio::spawn(async move {
            service
                .push_stream(tokio_stream::wrappers::ReceiverStream::new(orx))
                .await
        });
        let (opened, stopped_at) = tokio::select! {
            r = tokio::time::timeout(self.cfg.ack_deadline, &mut call) => (r, None),
            _ = stop.as_mut() => {
                let deadline = Instant::now() + self.cfg.flush;
                (tokio::time::timeout_at(deadline.into(), &mut call).await, Some(deadline))
            }
        };
        let mut acks = match opened {
            Ok(Ok(Ok(r))) => r.into_inner(),
            other => {
                call.abort();
                if let Ok(Ok(Err(s))) = other {
                    tracing::info!("push stream refused: {}", s.message());
                }
                return if stopped_at.is_some() {
                    Phase::Stopped
                } else {
                    Phase::Reconnect
                };
            }
        };
        // pending[..sent] are on this stream.
        let mut sent = 0usize;
        if let Some(deadline) = stopped_at {
            return self.flush(batches, &otx, &mut acks, sent, deadline).await;
        }
        loop {
            if self.host_done && self.pending.is_empty() {
                return Phase::Done;
            }
            let window = self.cfg.max_in_flight.max(1).min(self.cfg.buffer_batches);
            let can_send = sent < self.pending.len() && sent < window;
            let can_take = self.takes(window);
            let deadline = self.cfg.ack_deadline;
            let ack_wait = async {
                if sent == 0 {
                    std::future::pending::<()>().await;
                }
                tokio::time::timeout(deadline, acks.message()).await
            };
            tokio::select! {
                permit = otx.reserve(), if can_send => match permit {
                    Ok(p) => {
                        if let Some(m) = self.pending.get(sent).cloned() {
                            self.pending.mark_sent(m.sequence);
                            p.send(m);
                        }
                        sent += 1;
                    }
                    Err(_) => return Phase::Reconnect,
                },
                o = batches.recv(), if can_take => match o {
                    Some(b) => {
                        if let Err(e) = self.enqueue(b) {
                            return Phase::Failed(e);
                        }
                    }
                    None => self.host_done = true,
                },
                r = ack_wait => match r {
                    Ok(Ok(Some(ack))) => {
                        if !self.acknowledged(&ack) {
                            return Phase::Reconnect;
                        }
                        sent = sent.saturating_sub(1);
                        on_ack(&self.status, ack.latest_version);
                        if ack.finished {
                            tracing::info!(unsent = self.pending.len(), "the experiment is finished");
                            self.status.experiment_finished = true;
                            self.status.unwanted_transitions += self.pending.clear();
                            self.sync_buffer();
                            return Phase::Done;
                        }
                    }
                    Ok(Ok(None)) => return Phase::Reconnect,
                    Ok(Err(s)) => {
                        if s.code() == tonic::Code::InvalidArgument {
                            // The learner refused the first unacknowledged batch; nothing of it
                            // was stored, and it would be refused again.
                            tracing::error!("batch rejected: {}", s.message());
                            if let Some(b) = self.pending.pop_front() {
                                self.status.rejected_transitions += u64::from(b.count);
                            }
                            self.status.rejected_batches += 1;
                            self.sync_buffer();
                        } else if is_permanent_code(s.code()) {
                            return Phase::Failed(ClientError::rpc("push_stream", s));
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
                    let deadline = Instant::now() + self.cfg.flush;
                    return self.flush(batches, &otx, &mut acks, sent, deadline).await;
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
        st.acked_transitions_this_run += b.as_ref().map_or(0, |b| u64::from(b.count));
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
        st.max_version_lag = self.lags.max();
        self.sync_buffer();
        true
    }

    /// On stop: send what is unsent and what the host still hands over, and wait for
    /// acknowledgements, all before `deadline`. Exhausted sequence numbers end it with that error
    /// (after waiting for what was sent); otherwise it ends [`Phase::Stopped`].
    async fn flush(
        &mut self,
        batches: &mut mpsc::Receiver<Batch>,
        otx: &mpsc::Sender<v1::TransitionBatch>,
        acks: &mut tonic::Streaming<v1::PushAck>,
        sent: usize,
        deadline: Instant,
    ) -> Phase {
        tracing::info!("stopping: flushing");
        let send = |m: v1::TransitionBatch| async move {
            matches!(
                tokio::time::timeout_at(deadline.into(), otx.send(m)).await,
                Ok(Ok(()))
            )
        };
        let mut open = true;
        let unsent: Vec<v1::TransitionBatch> = self.pending.iter().skip(sent).cloned().collect();
        for m in unsent {
            self.pending.mark_sent(m.sequence);
            if !send(m).await {
                open = false;
                break;
            }
        }
        let mut exhausted = Ok(());
        while let Ok(Some(b)) = tokio::time::timeout_at(deadline.into(), batches.recv()).await {
            match self.enqueue(b) {
                Ok(Some(m)) => {
                    self.pending.mark_sent(m.sequence);
                    open = open && send(m).await
                }
                Ok(None) => {}
                Err(e) => {
                    exhausted = Err(e);
                    break;
                }
            }
        }
        while !self.pending.is_empty() && Instant::now() < deadline {
            match tokio::time::timeout_at(deadline.into(), acks.message()).await {
                Ok(Ok(Some(ack))) => {
                    if self
                        .pending
                        .front()
                        .is_some_and(|f| f.sequence == ack.sequence)
                        && let Some(b) = self.pending.pop_front()
                    {
                        self.status.acked_transitions_this_run += u64::from(b.count);
                    }
                    self.status.acked_transitions = ack.worker_accepted_transitions;
                    self.status.last_acked_sequence = ack.sequence;
                }
                _ => break,
            }
        }
        match exhausted {
            Ok(()) => Phase::Stopped,
            Err(e) => Phase::Failed(e),
        }
    }
}

#[cfg(test)]
mod tests {
    use concerto_policy::{ActorKind, ActorSpec, ObsLayout};

    use super::*;
    use crate::ClientConfig;
    use crate::lag::LAG_WINDOW;

    fn registration(last_sequence: u64, worker_id: u32) -> Registration {
        Registration {
            worker_id,
            lease: 1,
            run_config_json: "{}".into(),
            actor_spec: ActorSpec {
                layout: ObsLayout::new(1, 1),
                act_dim: 4,
                kind: ActorKind::Concerto,
                mlp_hidden: vec![4],
                concerto_hidden: 4,
                log_std_min: -5.0,
                log_std_max: 2.0,
            },
            obs_dim: 8,
            act_dim: 4,
            last_sequence,
            accepted_transitions: 0,
            env_steps: 0,
            latest_version: 1,
            condition: "40hz-standard".into(),
            finished: false,
            spec: None,
        }
    }

    /// An uploader towards a port where no learner listens (connections are refused).
    fn uploader(last_sequence: u64, worker_id: u32) -> Uploader {
        let refused = "http://127.0.0.1:1";
        uploader_between(refused, refused, last_sequence, worker_id)
    }

    /// An uploader whose first connection goes to `first` and every reconnect to `then`.
    fn uploader_between(first: &str, then: &str, last_sequence: u64, worker_id: u32) -> Uploader {
        let first = Connector::new(&ClientConfig::new(first)).unwrap();
        Uploader::new(
            Connector::new(&ClientConfig::new(then)).unwrap(),
            first.connect_lazy(),
            &registration(last_sequence, worker_id),
            "e",
            WorkerIdentity::Id(worker_id),
            UploadConfig::default(),
        )
    }

    fn batch(policy_version: u64) -> Batch {
        Batch {
            transitions: Vec::new(),
            policy_version,
            avg_reward: None,
            env_steps: 0,
            progress: Default::default(),
        }
    }

    /// A learner that accepts connections and never answers (a hung or stopped process).
    async fn hung_learner() -> (String, tokio::task::JoinHandle<()>) {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}", l.local_addr().unwrap());
        let held = tokio::spawn(async move {
            let mut conns = Vec::new();
            while let Ok((c, _)) = l.accept().await {
                conns.push(c);
            }
        });
        (url, held)
    }

    /// Run until a stop 300 ms in; the run must end within `limit` (the flush is 200 ms), where
    /// waiting out the learner's silence would take the call deadline (10 s).
    async fn stop_during(mut up: Uploader, limit: Duration) -> UploadStatus {
        up.cfg.flush = Duration::from_millis(200);
        let (tx, mut rx) = mpsc::channel(4);
        tx.send(batch(1)).await.unwrap();
        let stop = tokio::time::sleep(Duration::from_millis(300));
        let r = tokio::time::timeout(limit, up.run(&mut rx, stop, |_, _| {}))
            .await
            .expect("a stop ends the upload without waiting for the silent learner");
        assert!(r.is_ok(), "{r:?}");
        up.status().clone()
    }

    #[tokio::test]
    async fn a_stop_does_not_wait_for_a_stream_that_never_opens() {
        let (url, _held) = hung_learner().await;
        let st = stop_during(uploader_between(&url, &url, 0, 3), Duration::from_secs(3)).await;
        assert_eq!(st.acked_batches, 0);
        assert_eq!(st.reconnects, 0, "the first stream was still opening");
    }

    #[tokio::test]
    async fn a_stop_does_not_wait_for_a_registration_that_never_answers() {
        // The first learner refuses connections; the one it reconnects to hangs.
        let (url, _held) = hung_learner().await;
        let up = uploader_between("http://127.0.0.1:1", &url, 0, 5);
        let st = stop_during(up, Duration::from_secs(3)).await;
        assert_eq!(st.acked_batches, 0);
        assert!(st.reconnects >= 1, "{st:?}");
    }

    #[tokio::test]
    async fn sequence_exhaustion_stops_the_upload_without_wrapping() {
        let mut up = uploader(u64::MAX - 1, 4);
        let (tx, mut rx) = mpsc::channel(4);
        tx.send(batch(1)).await.unwrap();
        tx.send(batch(1)).await.unwrap();
        // The first connection fails; while backing off the uploader numbers what the host
        // hands over: u64::MAX, then nothing.
        let r = tokio::time::timeout(
            Duration::from_secs(30),
            up.run(&mut rx, std::future::pending(), |_, _| {}),
        )
        .await
        .expect("the upload ends by itself");
        assert!(
            matches!(r, Err(ClientError::SequenceExhausted { worker_id: 4 })),
            "{r:?}"
        );
        assert!(r.unwrap_err().is_permanent());
        let st = up.status();
        assert_eq!(st.last_sent_sequence, u64::MAX);
        assert_eq!(st.pending_batches, 1, "u64::MAX is kept for resending");
        assert_eq!(up.pending.front().map(|b| b.sequence), Some(u64::MAX));
    }

    #[tokio::test]
    async fn a_registration_at_u64_max_numbers_nothing() {
        let mut up = uploader(u64::MAX, 2);
        assert!(matches!(
            up.enqueue(batch(1)),
            Err(ClientError::SequenceExhausted { worker_id: 2 })
        ));
        assert!(up.pending.is_empty());
    }

    #[tokio::test]
    async fn the_version_lag_record_is_bounded() {
        let mut up = uploader(0, 1);
        let n = 3 * LAG_WINDOW as u64;
        for k in 1..=n {
            let m = up.enqueue(batch(k)).unwrap().unwrap();
            assert_eq!(m.sequence, k);
            // The learner is 3 versions ahead, except once, early on (10 ahead).
            let lag = if k == 5 { 10 } else { 3 };
            let ack = v1::PushAck {
                worker_id: 1,
                sequence: k,
                accepted: 0,
                duplicate: false,
                worker_accepted_transitions: 0,
                latest_version: k + lag,
                finished: false,
            };
            assert!(up.acknowledged(&ack));
            if k == 8 {
                assert_eq!(up.status().max_version_lag, 10, "in the second half of 8");
            }
            if k == 10 {
                assert_eq!(
                    up.status().max_version_lag,
                    3,
                    "5 is in the first half of 10"
                );
            }
        }
        assert_eq!(up.status().acked_batches, n);
        assert_eq!(up.status().max_version_lag, 3);
        assert!(up.lags.len() <= LAG_WINDOW, "{} lags kept", up.lags.len());
        assert!(up.pending.is_empty());
    }
}
