//! One connection to a learner: the endpoint (deadlines, keep-alive, TLS), the bearer-token
//! interceptor, and the unary calls a bench host makes.

use std::time::Duration;

use concerto_policy::{ActorSpec, Policy};
use concerto_proto::v1;
use concerto_proto::v1::experiment_service_client::ExperimentServiceClient;
use concerto_proto::v1::learner_service_client::LearnerServiceClient;
use concerto_proto::v1::policy_service_client::PolicyServiceClient;
use rand::Rng;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use crate::{ClientConfig, ClientError};

/// Largest message either side sends (a batch of a few thousand transitions).
const MAX_MESSAGE: usize = 64 << 20;

/// Adds `authorization: Bearer <token>` to every call.
#[derive(Clone)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl Interceptor for BearerToken {
    fn call(&mut self, mut r: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.0 {
            r.metadata_mut().insert("authorization", v.clone());
        }
        Ok(r)
    }
}

type AuthChannel = InterceptedService<Channel, BearerToken>;

/// Makes connections to one learner (cheap to clone; reconnecting is [`Connector::connect`]).
#[derive(Clone)]
pub struct Connector {
    url: String,
    endpoint: Endpoint,
    token: BearerToken,
    rpc_deadline: Duration,
}

impl Connector {
    /// Checks the URL, the TLS material and the token; does not connect yet.
    pub fn new(cfg: &ClientConfig) -> Result<Self, ClientError> {
        let bad_url = |reason: String| ClientError::Url {
            url: cfg.url.clone(),
            reason,
        };
        let https = cfg.url.starts_with("https://");
        if !https && !cfg.url.starts_with("http://") {
            return Err(bad_url("the scheme must be http:// or https://".into()));
        }
        if https != cfg.tls.is_some() {
            return Err(bad_url(if https {
                "https:// needs a CA certificate to trust (--tls-ca)".into()
            } else {
                "a TLS CA was given: use https://".into()
            }));
        }
        let mut endpoint = Endpoint::from_shared(cfg.url.clone())
            .map_err(|e| bad_url(e.to_string()))?
            .connect_timeout(cfg.connect_timeout)
            .timeout(cfg.rpc_deadline)
            .tcp_nodelay(true)
            .http2_keep_alive_interval(Duration::from_secs(10))
            .keep_alive_timeout(Duration::from_secs(10));
        if let Some(tls) = &cfg.tls {
            let mut t = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(&tls.ca_pem));
            if let Some(d) = &tls.domain {
                t = t.domain_name(d.clone());
            }
            endpoint = endpoint
                .tls_config(t)
                .map_err(|e| ClientError::Config(format!("TLS: {e}")))?;
        }
        let token = match &cfg.token {
            None => BearerToken(None),
            Some(t) => BearerToken(Some(format!("Bearer {t}").parse().map_err(|_| {
                ClientError::Config("the token must be printable ASCII".into())
            })?)),
        };
        Ok(Self {
            url: cfg.url.clone(),
            endpoint,
            token,
            rpc_deadline: cfg.rpc_deadline,
        })
    }

    pub fn url(&self) -> &str {
        &self.url
    }

    /// One TCP (+ TLS) connection with HTTP/2 keep-alive.
    pub async fn connect(&self) -> Result<LearnerClient, ClientError> {
        let ch = self
            .endpoint
            .connect()
            .await
            .map_err(|source| ClientError::Connect {
                url: self.url.clone(),
                source,
            })?;
        Ok(LearnerClient {
            ch: InterceptedService::new(ch, self.token.clone()),
            rpc_deadline: self.rpc_deadline,
        })
    }

    /// A client that connects on its first call instead of now (a learner that is away shows as
    /// that call's error, e.g. `UNAVAILABLE`). Must be called inside a tokio runtime.
    pub fn connect_lazy(&self) -> LearnerClient {
        LearnerClient {
            ch: InterceptedService::new(self.endpoint.connect_lazy(), self.token.clone()),
            rpc_deadline: self.rpc_deadline,
        }
    }

    /// Connect and register, retrying with [`backoff`] while the learner is unreachable or
    /// restoring (up to `max_attempts`); a permanent refusal ends it at once (e.g. another live
    /// process holds the worker id: `ALREADY_EXISTS`).
    pub async fn register_with_retry(
        &self,
        experiment: &str,
        who: &WorkerIdentity,
        max_attempts: u32,
    ) -> Result<(LearnerClient, Registration), ClientError> {
        let mut attempt = 0;
        loop {
            let r = match self.connect().await {
                Ok(c) => c.register(experiment, who, 0).await.map(|r| (c, r)),
                Err(e) => Err(e),
            };
            match r {
                Ok(ok) => return Ok(ok),
                Err(e) if e.is_permanent() || attempt + 1 >= max_attempts => return Err(e),
                Err(e) => tracing::info!("register: {e}; retrying"),
            }
            tokio::time::sleep(backoff(attempt)).await;
            attempt += 1;
        }
    }
}

/// How a worker asks the learner to know it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WorkerIdentity {
    /// A fixed worker id (a bench that wants a number).
    Id(u32),
    /// A name (e.g. the host name): the learner gives it a worker id and keeps it, so a restarted
    /// worker with the same name resumes its sequence.
    Name(String),
}

impl std::fmt::Display for WorkerIdentity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WorkerIdentity::Id(id) => write!(f, "worker id {id}"),
            WorkerIdentity::Name(n) => write!(f, "worker `{n}`"),
        }
    }
}

/// What the learner tells a worker that registers.
#[derive(Clone, Debug)]
pub struct Registration {
    /// The worker id every batch carries (the fixed one, or the one the name was given).
    pub worker_id: u32,
    /// The lease every batch carries; another process cannot register this id while it is held.
    pub lease: u64,
    /// The experiment's resolved run configuration (JSON; `rollout` builds the bench).
    pub run_config_json: String,
    pub actor_spec: ActorSpec,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Highest sequence already acknowledged for this worker id: resend only what is above.
    pub last_sequence: u64,
    /// Transitions of this worker id already in replay.
    pub accepted_transitions: u64,
    /// Env steps the learner has counted for this worker id (every earlier process under it):
    /// a process's batches count on from here.
    pub env_steps: u64,
    pub latest_version: u64,
    /// The Table 1 condition the experiment trains on.
    pub condition: String,
    /// The experiment has reached its `max_env_steps` and takes no more batches.
    pub finished: bool,
    /// What the experiment trains (condition, plant, ...): a simulated bench is built from it.
    pub spec: Option<v1::ExperimentSpec>,
}

/// A connected client; clones share the connection.
#[derive(Clone)]
pub struct LearnerClient {
    ch: AuthChannel,
    rpc_deadline: Duration,
}

impl LearnerClient {
    fn req<T>(&self, m: T) -> tonic::Request<T> {
        let mut r = tonic::Request::new(m);
        r.set_timeout(self.rpc_deadline);
        r
    }

    pub(crate) fn learner_service(&self) -> LearnerServiceClient<AuthChannel> {
        LearnerServiceClient::new(self.ch.clone())
            .max_decoding_message_size(MAX_MESSAGE)
            .max_encoding_message_size(MAX_MESSAGE)
    }

    pub fn experiment_service(&self) -> ExperimentServiceClient<AuthChannel> {
        ExperimentServiceClient::new(self.ch.clone())
    }

    /// Register a worker with an experiment; `previous_lease` is the lease this process held
    /// before (0 = none), so a reconnecting worker keeps its id and its unsent batches stay valid.
    pub async fn register(
        &self,
        experiment: &str,
        who: &WorkerIdentity,
        previous_lease: u64,
    ) -> Result<Registration, ClientError> {
        let (worker_id, worker_name) = match who {
            WorkerIdentity::Id(id) => (*id, String::new()),
            WorkerIdentity::Name(n) => (0, n.clone()),
        };
        let r = self
            .learner_service()
            .register(self.req(v1::RegisterRequest {
                experiment_id: experiment.to_string(),
                worker_id,
                worker_name,
                lease: previous_lease,
            }))
            .await
            .map_err(|s| ClientError::rpc("register", s))?
            .into_inner();
        let actor_spec: ActorSpec = serde_json_spec(&r.actor_spec_json)?;
        if let WorkerIdentity::Id(id) = who
            && r.worker_id != *id
        {
            return Err(ClientError::Protocol(format!(
                "registered worker id {id}, the learner answered {}",
                r.worker_id
            )));
        }
        Ok(Registration {
            worker_id: r.worker_id,
            lease: r.lease,
            run_config_json: r.run_config_json,
            actor_spec,
            obs_dim: r.obs_dim as usize,
            act_dim: r.act_dim as usize,
            last_sequence: r.last_sequence,
            accepted_transitions: r.accepted_transitions,
            env_steps: r.env_steps,
            latest_version: r.latest_version,
            condition: r.condition,
            finished: r.finished,
            spec: r.spec,
        })
    }

    /// The experiment's latest published policy version (cheap; poll it).
    pub async fn latest_version(&self, experiment: &str) -> Result<u64, ClientError> {
        Ok(PolicyServiceClient::new(self.ch.clone())
            .latest_version(self.req(v1::LatestVersionRequest {
                experiment_id: experiment.to_string(),
            }))
            .await
            .map_err(|s| ClientError::rpc("latest_version", s))?
            .into_inner()
            .version)
    }

    /// The flat weights of a policy version (0 = latest), chunk offsets checked.
    pub async fn fetch_weights(
        &self,
        experiment: &str,
        version: u64,
    ) -> Result<(u64, Vec<f32>), ClientError> {
        self.download(experiment, version, v1::PolicyFormat::Flat, |c| {
            std::mem::take(&mut c.weights)
        })
        .await
    }

    /// A policy version (0 = latest) as the learner's ONNX model (the bytes of an `.onnx` file,
    /// docs/bench-host.md), for a host that runs an ONNX runtime instead of [`Policy`].
    pub async fn fetch_onnx(
        &self,
        experiment: &str,
        version: u64,
    ) -> Result<(u64, Vec<u8>), ClientError> {
        self.download(experiment, version, v1::PolicyFormat::Onnx, |c| {
            std::mem::take(&mut c.model)
        })
        .await
    }

    /// `GetPolicy` in `format`, its chunks reassembled (offsets and the total checked, in the
    /// format's unit: floats or bytes).
    async fn download<T>(
        &self,
        experiment: &str,
        version: u64,
        format: v1::PolicyFormat,
        take: impl Fn(&mut v1::PolicyChunk) -> Vec<T>,
    ) -> Result<(u64, Vec<T>), ClientError> {
        let mut s = PolicyServiceClient::new(self.ch.clone())
            .get_policy(self.req(v1::GetPolicyRequest {
                experiment_id: experiment.to_string(),
                version,
                format: format as i32,
            }))
            .await
            .map_err(|s| ClientError::rpc("get_policy", s))?
            .into_inner();
        let mut out = Vec::new();
        let mut got_version = version;
        let mut total = None;
        loop {
            let chunk = tokio::time::timeout(self.rpc_deadline, s.message())
                .await
                .map_err(|_| ClientError::Timeout(self.rpc_deadline))?
                .map_err(|s| ClientError::rpc("get_policy", s))?;
            let Some(mut chunk) = chunk else { break };
            if chunk.offset != out.len() as u64 {
                return Err(ClientError::Protocol(format!(
                    "policy chunk at offset {} after {} elements",
                    chunk.offset,
                    out.len()
                )));
            }
            got_version = chunk.version;
            total = Some(chunk.total);
            out.extend(take(&mut chunk));
        }
        if total != Some(out.len() as u64) {
            return Err(ClientError::Protocol(format!(
                "policy download incomplete: {} of {:?} elements",
                out.len(),
                total
            )));
        }
        Ok((got_version, out))
    }

    /// A policy version (0 = latest) built for local inference.
    pub async fn fetch_policy(
        &self,
        experiment: &str,
        version: u64,
        spec: &ActorSpec,
    ) -> Result<(u64, Policy), ClientError> {
        let (v, w) = self.fetch_weights(experiment, version).await?;
        Ok((v, Policy::from_weights(spec, &w)?))
    }

    /// Every experiment the learner has, with its state and figures (sorted by id).
    pub async fn experiments(&self) -> Result<Vec<v1::ExperimentRow>, ClientError> {
        Ok(self
            .experiment_service()
            .list_experiments(self.req(v1::ListExperimentsRequest {}))
            .await
            .map_err(|s| ClientError::rpc("list_experiments", s))?
            .into_inner()
            .experiments)
    }

    /// The experiment a farm worker should fly now (`None`: none is running; `.1`: the farm
    /// has finished).
    pub async fn assign(&self) -> Result<(Option<String>, bool), ClientError> {
        let r = self
            .experiment_service()
            .assign_worker(self.req(v1::AssignWorkerRequest {}))
            .await
            .map_err(|s| ClientError::rpc("assign_worker", s))?
            .into_inner();
        Ok((
            (!r.experiment_id.is_empty()).then_some(r.experiment_id),
            r.farm_finished,
        ))
    }

    /// An experiment's status (learner step, versions, replay, per-worker ledger).
    pub async fn experiment(&self, id: &str) -> Result<v1::ExperimentStatus, ClientError> {
        Ok(self
            .experiment_service()
            .get_experiment(self.req(v1::GetExperimentRequest {
                experiment_id: id.to_string(),
            }))
            .await
            .map_err(|s| ClientError::rpc("get_experiment", s))?
            .into_inner())
    }
}

fn serde_json_spec(s: &str) -> Result<ActorSpec, ClientError> {
    serde_json::from_str(s)
        .map_err(|e| ClientError::Protocol(format!("unreadable actor spec: {e}")))
}

/// Jittered exponential backoff: 100 ms · 2^attempt, at most 5 s, times 0.5–1.5.
pub fn backoff(attempt: u32) -> Duration {
    let base = 100.0 * 2f64.powi(attempt.min(6) as i32);
    let jitter = rand::rng().random_range(0.5..1.5);
    Duration::from_millis((base.min(5000.0) * jitter) as u64)
}
