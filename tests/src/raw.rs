//! Speaking `concerto.v1` by hand, as a wrong or hostile client would: a tonic codec that sends bytes
//! as they are and hands back the response bytes, hand-written prost mirrors of the messages the
//! tests use (wire-compatible with `proto/concerto/v1`, independent of the generated code, so a change
//! of the generated Rust types does not break the tests), byte-level builders of malformed and huge
//! messages, and small helpers to collect several expectations before failing.

use std::collections::BTreeSet;
use std::fmt::Display;
use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result};
use bytes::{BufMut, Bytes};
use prost::Message;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::codec::{Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};
use tonic::codegen::http::uri::PathAndQuery;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Status, Streaming};

pub const CREATE_EXPERIMENT: &str = "/concerto.v1.ExperimentService/CreateExperiment";
pub const GET_EXPERIMENT: &str = "/concerto.v1.ExperimentService/GetExperiment";
pub const REGISTER: &str = "/concerto.v1.LearnerService/Register";
pub const PUSH: &str = "/concerto.v1.LearnerService/Push";
pub const PUSH_STREAM: &str = "/concerto.v1.LearnerService/PushStream";

/// Hand-written mirrors of the `concerto.v1` messages (same field numbers and wire types).
pub mod msg {
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct ExperimentSpec {
        #[prost(string, tag = "1")]
        pub condition: String,
        #[prost(string, tag = "2")]
        pub controller: String,
        #[prost(string, tag = "3")]
        pub preset: String,
        #[prost(string, tag = "4")]
        pub config_toml: String,
        #[prost(uint64, tag = "5")]
        pub seed: u64,
        #[prost(string, tag = "6")]
        pub actor: String,
        #[prost(bool, tag = "7")]
        pub no_composer: bool,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct CreateExperimentRequest {
        #[prost(message, optional, tag = "1")]
        pub spec: Option<ExperimentSpec>,
        #[prost(string, tag = "2")]
        pub experiment_id: String,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct CreateExperimentResponse {
        #[prost(string, tag = "1")]
        pub experiment_id: String,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct GetExperimentRequest {
        #[prost(string, tag = "1")]
        pub experiment_id: String,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct WorkerStatus {
        #[prost(uint32, tag = "1")]
        pub worker_id: u32,
        #[prost(uint64, tag = "2")]
        pub last_sequence: u64,
        #[prost(uint64, tag = "3")]
        pub accepted_transitions: u64,
        /// A plain proto3 `double`: absent on the wire means 0.0, so "no report" must be sent as NaN.
        #[prost(double, tag = "4")]
        pub avg_reward: f64,
        #[prost(uint64, tag = "5")]
        pub policy_version: u64,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct ExperimentStatus {
        #[prost(string, tag = "1")]
        pub experiment_id: String,
        #[prost(message, optional, tag = "2")]
        pub spec: Option<ExperimentSpec>,
        #[prost(uint64, tag = "3")]
        pub learner_step: u64,
        #[prost(uint64, tag = "4")]
        pub policy_version: u64,
        #[prost(uint64, tag = "5")]
        pub replay_size: u64,
        #[prost(uint64, tag = "6")]
        pub transitions_accepted: u64,
        #[prost(double, tag = "7")]
        pub best_avg_reward: f64,
        #[prost(double, tag = "8")]
        pub current_avg_reward: f64,
        #[prost(uint64, tag = "9")]
        pub updates: u64,
        #[prost(message, repeated, tag = "10")]
        pub workers: Vec<WorkerStatus>,
        #[prost(string, tag = "11")]
        pub run_config_json: String,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct RegisterRequest {
        #[prost(string, tag = "1")]
        pub experiment_id: String,
        #[prost(uint32, tag = "2")]
        pub worker_id: u32,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct RegisterResponse {
        #[prost(string, tag = "1")]
        pub run_config_json: String,
        #[prost(string, tag = "2")]
        pub actor_spec_json: String,
        #[prost(uint32, tag = "3")]
        pub obs_dim: u32,
        #[prost(uint32, tag = "4")]
        pub act_dim: u32,
        #[prost(uint64, tag = "5")]
        pub last_sequence: u64,
        #[prost(uint64, tag = "6")]
        pub accepted_transitions: u64,
        #[prost(uint64, tag = "7")]
        pub latest_version: u64,
        #[prost(string, tag = "8")]
        pub condition: String,
    }

    /// `TransitionBatch` with `avg_reward` as `optional double` (field 11): `None` leaves it off the
    /// wire.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct TransitionBatch {
        #[prost(string, tag = "1")]
        pub experiment_id: String,
        #[prost(uint32, tag = "2")]
        pub worker_id: u32,
        #[prost(uint64, tag = "3")]
        pub sequence: u64,
        #[prost(uint64, tag = "4")]
        pub policy_version: u64,
        #[prost(uint32, tag = "5")]
        pub count: u32,
        #[prost(float, repeated, tag = "6")]
        pub obs: Vec<f32>,
        #[prost(float, repeated, tag = "7")]
        pub action: Vec<f32>,
        #[prost(float, repeated, tag = "8")]
        pub reward: Vec<f32>,
        #[prost(float, repeated, tag = "9")]
        pub next_obs: Vec<f32>,
        #[prost(bool, repeated, tag = "10")]
        pub done: Vec<bool>,
        #[prost(double, optional, tag = "11")]
        pub avg_reward: Option<f64>,
        #[prost(uint64, tag = "12")]
        pub env_steps: u64,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct PushAck {
        #[prost(uint32, tag = "1")]
        pub worker_id: u32,
        #[prost(uint64, tag = "2")]
        pub sequence: u64,
        #[prost(uint32, tag = "3")]
        pub accepted: u32,
        #[prost(bool, tag = "4")]
        pub duplicate: bool,
        #[prost(uint64, tag = "5")]
        pub worker_accepted_transitions: u64,
        #[prost(uint64, tag = "6")]
        pub latest_version: u64,
    }
}

/// One request message as raw bytes, possibly in several pieces (concatenated on the wire), so
/// that many huge messages can share one zero-filled buffer.
#[derive(Clone, Debug, Default)]
pub struct Frame(pub Vec<Bytes>);

impl Frame {
    pub fn len(&self) -> usize {
        self.0.iter().map(Bytes::len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl From<Vec<u8>> for Frame {
    fn from(v: Vec<u8>) -> Self {
        Frame(vec![Bytes::from(v)])
    }
}

impl From<Bytes> for Frame {
    fn from(b: Bytes) -> Self {
        Frame(vec![b])
    }
}

/// Encodes a [`Frame`] as is; decodes a response message to its bytes.
#[derive(Clone, Copy, Debug, Default)]
pub struct RawCodec;

#[derive(Clone, Copy, Debug, Default)]
pub struct RawEncoder;

#[derive(Clone, Copy, Debug, Default)]
pub struct RawDecoder;

impl Encoder for RawEncoder {
    type Item = Frame;
    type Error = Status;

    fn encode(&mut self, item: Frame, dst: &mut EncodeBuf<'_>) -> Result<(), Status> {
        dst.reserve(item.len());
        for b in item.0 {
            dst.put_slice(&b);
        }
        Ok(())
    }
}

impl Decoder for RawDecoder {
    type Item = Bytes;
    type Error = Status;

    fn decode(&mut self, src: &mut DecodeBuf<'_>) -> Result<Option<Bytes>, Status> {
        use bytes::Buf;
        Ok(Some(src.copy_to_bytes(src.remaining())))
    }
}

impl Codec for RawCodec {
    type Encode = Frame;
    type Decode = Bytes;
    type Encoder = RawEncoder;
    type Decoder = RawDecoder;

    fn encoder(&mut self) -> RawEncoder {
        RawEncoder
    }

    fn decoder(&mut self) -> RawDecoder {
        RawDecoder
    }
}

/// A raw gRPC client on its own HTTP/2 connection.
#[derive(Clone, Debug)]
pub struct Raw {
    pub channel: Channel,
    grpc: tonic::client::Grpc<Channel>,
}

fn path(p: &'static str) -> PathAndQuery {
    PathAndQuery::from_static(p)
}

fn decode<M: Message + Default>(b: Bytes) -> Result<M, Status> {
    M::decode(b).map_err(|e| Status::internal(format!("test client: undecodable response: {e}")))
}

impl Raw {
    /// Connect (3 s) with a per-call deadline of `timeout`.
    pub async fn connect_with(url: &str, timeout: Duration) -> Result<Raw> {
        let channel = Endpoint::from_shared(url.to_string())?
            .connect_timeout(Duration::from_secs(3))
            .timeout(timeout)
            // Read whatever status the server sends, however long its message: the tests judge it.
            .http2_max_header_list_size(16 << 20)
            .connect()
            .await
            .with_context(|| format!("connecting to {url}"))?;
        Ok(Raw::new(channel))
    }

    /// Connect with a 10 s per-call deadline.
    pub async fn connect(url: &str) -> Result<Raw> {
        Raw::connect_with(url, Duration::from_secs(10)).await
    }

    pub fn new(channel: Channel) -> Raw {
        let grpc = tonic::client::Grpc::new(channel.clone())
            .max_decoding_message_size(64 << 20)
            .max_encoding_message_size(usize::MAX);
        Raw { channel, grpc }
    }

    /// One unary call with raw request bytes; the response's bytes.
    pub async fn unary_bytes(
        &self,
        p: &'static str,
        body: impl Into<Frame>,
    ) -> Result<Bytes, Status> {
        let mut g = self.grpc.clone();
        g.ready()
            .await
            .map_err(|e| Status::unavailable(format!("test client: channel not ready: {e}")))?;
        Ok(g.unary(tonic::Request::new(body.into()), path(p), RawCodec)
            .await?
            .into_inner())
    }

    /// One unary call with a prost message, the response decoded as `R`.
    pub async fn call<R: Message + Default>(
        &self,
        p: &'static str,
        req: &impl Message,
    ) -> Result<R, Status> {
        decode(self.unary_bytes(p, req.encode_to_vec()).await?)
    }

    /// Open a client-streaming + server-streaming call: what is sent on the returned sender goes
    /// out as one message each; the stream stays open while the sender lives.
    pub async fn open_stream(
        &self,
        p: &'static str,
    ) -> Result<(mpsc::Sender<Frame>, Streaming<Bytes>), Status> {
        let (tx, rx) = mpsc::channel::<Frame>(4);
        let mut g = self.grpc.clone();
        g.ready()
            .await
            .map_err(|e| Status::unavailable(format!("test client: channel not ready: {e}")))?;
        let r = g
            .streaming(
                tonic::Request::new(ReceiverStream::new(rx)),
                path(p),
                RawCodec,
            )
            .await?;
        Ok((tx, r.into_inner()))
    }

    /// A server-streaming call of one raw request message; its response stream.
    pub async fn server_stream(
        &self,
        p: &'static str,
        body: impl Into<Frame>,
    ) -> Result<Streaming<Bytes>, Status> {
        let mut g = self.grpc.clone();
        g.ready()
            .await
            .map_err(|e| Status::unavailable(format!("test client: channel not ready: {e}")))?;
        Ok(
            g.server_streaming(tonic::Request::new(body.into()), path(p), RawCodec)
                .await?
                .into_inner(),
        )
    }

    pub async fn register(&self, id: &str, worker: u32) -> Result<msg::RegisterResponse, Status> {
        self.call(
            REGISTER,
            &msg::RegisterRequest {
                experiment_id: id.into(),
                worker_id: worker,
            },
        )
        .await
    }

    pub async fn get_experiment(&self, id: &str) -> Result<msg::ExperimentStatus, Status> {
        self.call(
            GET_EXPERIMENT,
            &msg::GetExperimentRequest {
                experiment_id: id.into(),
            },
        )
        .await
    }

    pub async fn create(&self, id: &str, spec: msg::ExperimentSpec) -> Result<String, Status> {
        let r: msg::CreateExperimentResponse = self
            .call(
                CREATE_EXPERIMENT,
                &msg::CreateExperimentRequest {
                    spec: Some(spec),
                    experiment_id: id.into(),
                },
            )
            .await?;
        Ok(r.experiment_id)
    }

    pub async fn push(&self, b: &msg::TransitionBatch) -> Result<msg::PushAck, Status> {
        self.call(PUSH, b).await
    }

    pub async fn push_bytes(&self, b: impl Into<Frame>) -> Result<msg::PushAck, Status> {
        decode(self.unary_bytes(PUSH, b).await?)
    }
}

/// Decode one message of a response stream as a `PushAck`.
pub fn ack(b: Bytes) -> Result<msg::PushAck, Status> {
    decode(b)
}

/// The spec the tests create experiments with: 40 Hz standard, PID partner, default preset.
pub fn spec(config_toml: &str) -> msg::ExperimentSpec {
    msg::ExperimentSpec {
        condition: "40hz-standard".into(),
        controller: "pid".into(),
        preset: "default".into(),
        config_toml: config_toml.into(),
        seed: 0,
        actor: String::new(),
        no_composer: false,
    }
}

/// The text of `small_config`.
pub const SMALL_TOML: &str = "[sac]\nlearning_starts = 256\nreplay_capacity = 100000\n\n[learner]\npublish_every_updates = 250\n";

/// A valid batch of `count` transitions (zero observations and actions, reward -0.1).
pub fn batch(
    id: &str,
    worker: u32,
    sequence: u64,
    count: usize,
    obs_dim: usize,
    avg_reward: Option<f64>,
) -> msg::TransitionBatch {
    msg::TransitionBatch {
        experiment_id: id.into(),
        worker_id: worker,
        sequence,
        policy_version: 0,
        count: count as u32,
        obs: vec![0.0; count * obs_dim],
        action: vec![0.0; count * 4],
        reward: vec![-0.1; count],
        next_obs: vec![0.0; count * obs_dim],
        done: vec![false; count],
        avg_reward,
        env_steps: count as u64,
    }
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field's key and length (wire type 2).
fn put_len_field_head(out: &mut Vec<u8>, field: u32, len: usize) {
    put_varint(out, (u64::from(field) << 3) | 2);
    put_varint(out, len as u64);
}

/// Bytes that are not a protobuf message: field 1 (a string) announces 100 bytes, 3 follow.
pub fn garbage() -> Vec<u8> {
    vec![0x0a, 100, b'a', b'b', b'c']
}

/// A valid batch whose `experiment_id` (field 1) is the bytes 0xff 0xfe, not UTF-8.
pub fn non_utf8_id_batch(worker: u32, sequence: u64, obs_dim: usize) -> Vec<u8> {
    let mut b = batch("", worker, sequence, 1, obs_dim, Some(0.1));
    b.experiment_id.clear();
    let mut out = vec![0x0a, 2, 0xff, 0xfe];
    b.encode(&mut out).expect("encode into a Vec");
    out
}

/// A batch message of `count` transitions whose float arrays are all zeros, built without
/// materialising floats: the pieces share one zero-filled buffer. `avg_reward` is left off.
pub fn zero_batch_frame(
    id: &str,
    worker: u32,
    sequence: u64,
    count: usize,
    obs_dim: usize,
    zeros: &Bytes,
) -> Frame {
    let head = msg::TransitionBatch {
        experiment_id: id.into(),
        worker_id: worker,
        sequence,
        count: count as u32,
        ..Default::default()
    }
    .encode_to_vec();
    let mut pieces = vec![Bytes::from(head)];
    for (field, len) in [
        (6, count * obs_dim * 4),
        (7, count * 4 * 4),
        (8, count * 4),
        (9, count * obs_dim * 4),
        (10, count),
    ] {
        let mut h = Vec::new();
        put_len_field_head(&mut h, field, len);
        pieces.push(Bytes::from(h));
        assert!(zeros.len() >= len, "zero buffer too small");
        pieces.push(zeros.slice(..len));
    }
    Frame(pieces)
}

/// A message with a valid header and an `obs` field of `obs_bytes` zero bytes (too many floats
/// for its `count` of 1; it is meant to be refused for its size before anything looks at it).
pub fn oversized_batch(id: &str, obs_bytes: usize) -> Frame {
    let mut head = msg::TransitionBatch {
        experiment_id: id.into(),
        worker_id: 1,
        sequence: 1,
        count: 1,
        ..Default::default()
    }
    .encode_to_vec();
    put_len_field_head(&mut head, 6, obs_bytes);
    Frame(vec![Bytes::from(head), Bytes::from(vec![0u8; obs_bytes])])
}

/// A status in one short line: `Code: message` (message cut at 300 characters).
pub fn show(s: &Status) -> String {
    let m: String = s.message().chars().take(300).collect();
    let cut = if s.message().chars().count() > 300 {
        format!("… ({} bytes)", s.message().len())
    } else {
        String::new()
    };
    format!("{:?}: {m}{cut}", s.code())
}

/// `OK` or the status of a result.
pub fn outcome<T>(r: &Result<T, Status>) -> String {
    match r {
        Ok(_) => "OK".into(),
        Err(s) => show(s),
    }
}

/// True if `r` failed with `code`.
pub fn is_code<T>(r: &Result<T, Status>, code: Code) -> bool {
    matches!(r, Err(s) if s.code() == code)
}

/// Expectations collected without stopping at the first one, so that one run reports everything
/// that is off; `finish` fails the test if any did not hold.
#[derive(Debug)]
pub struct Checks {
    name: String,
    failed: Vec<String>,
    passed: usize,
}

impl Checks {
    pub fn new(name: &str) -> Checks {
        Checks {
            name: name.into(),
            failed: Vec::new(),
            passed: 0,
        }
    }

    /// Record whether `ok` holds; `what` says what was expected and what was seen.
    pub fn check(&mut self, ok: bool, what: impl Display) -> bool {
        if ok {
            self.passed += 1;
            eprintln!("[{}] ok: {what}", self.name);
        } else {
            eprintln!("[{}] FAILED: {what}", self.name);
            self.failed.push(what.to_string());
        }
        ok
    }

    pub fn failures(&self) -> usize {
        self.failed.len()
    }

    /// Panic listing every expectation that did not hold.
    pub fn finish(self) {
        if !self.failed.is_empty() {
            panic!(
                "{}: {} of {} expectations failed:\n  - {}",
                self.name,
                self.failed.len(),
                self.failed.len() + self.passed,
                self.failed.join("\n  - ")
            );
        }
    }
}

/// Every path under `root` (files and directories), relative, sorted.
pub fn tree(root: &Path) -> BTreeSet<String> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeSet<String>) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            let rel = p.strip_prefix(root).unwrap_or(&p).display().to_string();
            let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
            out.insert(if is_dir { format!("{rel}/") } else { rel });
            if is_dir {
                walk(root, &p, out);
            }
        }
    }
    let mut out = BTreeSet::new();
    walk(root, root, &mut out);
    out
}

/// Every regular file under `root` (absolute paths).
pub fn files(root: &Path) -> Vec<std::path::PathBuf> {
    tree(root)
        .into_iter()
        .filter(|p| !p.ends_with('/'))
        .map(|p| root.join(p))
        .collect()
}

/// The value of the sample `name{labels}` (labels exactly as written) in a Prometheus text page.
pub fn sample(page: &str, series: &str) -> Option<f64> {
    page.lines().filter(|l| !l.starts_with('#')).find_map(|l| {
        l.strip_prefix(series)?
            .strip_prefix(' ')?
            .trim()
            .parse()
            .ok()
    })
}

/// `VmHWM` (peak resident set) of a process, in bytes.
pub fn peak_rss(pid: u32) -> Result<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let kb: u64 = s
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .context("no VmHWM line")?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()?;
    Ok(kb * 1024)
}

/// Why a process ended, from its log: the lines that say `panicked`, `memory allocation` or
/// `error` (at most 3), else the last 6 lines.
pub fn log_reason(p: &Path) -> String {
    let s = std::fs::read_to_string(p).unwrap_or_default();
    let hits: Vec<&str> = s
        .lines()
        .filter(|l| {
            l.contains("panicked") || l.contains("memory allocation") || l.starts_with("error")
        })
        .take(3)
        .collect();
    if hits.is_empty() {
        log_tail(p, 6)
    } else {
        hits.join("\n")
    }
}

/// The last `n` lines of a log file.
pub fn log_tail(p: &Path, n: usize) -> String {
    let s = std::fs::read_to_string(p).unwrap_or_default();
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// Connect once the learner answers health `SERVING` (it restores its experiments first), polling
/// every 100 ms until `timeout`.
pub async fn connect_serving(url: &str, timeout: Duration) -> Result<Raw> {
    use tonic_health::pb::health_check_response::ServingStatus;
    let t = std::time::Instant::now();
    loop {
        let last = match Raw::connect(url).await {
            Ok(raw) => {
                let mut h = tonic_health::pb::health_client::HealthClient::new(raw.channel.clone());
                match h
                    .check(tonic_health::pb::HealthCheckRequest {
                        service: String::new(),
                    })
                    .await
                {
                    Ok(r) if r.get_ref().status == ServingStatus::Serving as i32 => return Ok(raw),
                    Ok(r) => format!("health status {}", r.get_ref().status),
                    Err(s) => show(&s),
                }
            }
            Err(e) => format!("{e:#}"),
        };
        if t.elapsed() > timeout {
            anyhow::bail!("learner at {url} not serving within {timeout:?}: {last}");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}
