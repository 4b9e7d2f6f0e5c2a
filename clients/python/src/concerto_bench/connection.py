"""One connection to a learner: the channel (TLS, keep-alive, message limits), the bearer token on
every call, deadlines, and the calls a bench host makes. The counterpart of
``crates/concerto-client/src/connection.rs``.

Every unary call has a deadline (10 s by default) so a learner that vanished shows as an error,
never as a host that hangs; every grpc error is turned into a :class:`~concerto_bench.errors.RpcError`
that says whether retrying can help.
"""

from __future__ import annotations

import json
import logging
import random
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Tuple, TypeVar, Union

import grpc

from ._proto import experiment_pb2, experiment_pb2_grpc, learner_pb2, learner_pb2_grpc
from ._proto import policy_pb2, policy_pb2_grpc
from .errors import AckTimeout, ConfigError, ConcertoError, ProtocolError, rpc_error
from .observation import ObservationSpec

log = logging.getLogger("concerto_bench")

#: Largest message either side sends (the learner's limit too).
MAX_MESSAGE = 64 << 20

T = TypeVar("T")


def backoff(attempt: int, rng: Optional[random.Random] = None) -> float:
    """Jittered exponential backoff, seconds: 0.1·2^attempt, at most 5, times 0.5–1.5 (the Rust
    client's), so that many hosts reconnecting to a restarted learner do not arrive in step."""
    base = min(0.1 * 2.0 ** min(attempt, 6), 5.0)
    return base * (rng or random).uniform(0.5, 1.5)


def read_token(path: Union[str, Path]) -> str:
    """The first line of a token file, trimmed. An empty file is an error, not "no token" (a
    learner with --token-file would refuse every call, and the reason would be hard to see)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError(f"cannot read token file {p}: {e}") from e
    lines = text.splitlines()
    token = lines[0].strip() if lines else ""
    if not token:
        raise ConfigError(f"token file {p} is empty")
    return token


@dataclass(frozen=True)
class ConnectionConfig:
    """Everything needed to reach a learner (cheap to copy; each connection is made from it)."""

    url: str
    token: Optional[str] = None
    #: PEM of the CA that signed the learner's certificate (https:// only).
    ca_pem: Optional[bytes] = None
    #: The name to check the learner's certificate against (default: the URL's host).
    domain: Optional[str] = None
    #: Deadline of each unary call and of each message of a policy download, s.
    rpc_deadline: float = 10.0
    #: How long a connection attempt may take, s.
    connect_timeout: float = 3.0

    def target(self) -> Tuple[str, bool]:
        """``host:port`` and whether TLS is used; checks the URL against the TLS material."""
        if self.url.startswith("https://"):
            https, rest = True, self.url[len("https://") :]
        elif self.url.startswith("http://"):
            https, rest = False, self.url[len("http://") :]
        else:
            raise ConfigError(f"bad learner URL `{self.url}`: the scheme must be http:// or https://")
        rest = rest.rstrip("/")
        if not rest or "/" in rest:
            raise ConfigError(f"bad learner URL `{self.url}`: expected scheme://host:port")
        if https and self.ca_pem is None:
            raise ConfigError(f"bad learner URL `{self.url}`: https:// needs a CA certificate to trust (ca=)")
        if not https and self.ca_pem is not None:
            raise ConfigError(f"bad learner URL `{self.url}`: a TLS CA was given: use https://")
        if self.domain is not None and self.ca_pem is None:
            raise ConfigError("a TLS domain needs a CA certificate (ca=)")
        if self.token is not None and not all(33 <= ord(c) < 127 for c in self.token):
            raise ConfigError("the token must be printable ASCII without spaces")
        return rest, https


@dataclass
class Registration:
    """What the learner tells a worker that registers (``RegisterResponse``)."""

    worker_id: int
    lease: int
    last_sequence: int
    accepted_transitions: int
    latest_version: int
    observation: ObservationSpec
    actor_spec_json: str
    run_config_json: str
    obs_dim: int
    act_dim: int
    condition: str
    finished: bool
    spec: Any = None
    #: Env steps the learner has counted for this worker id (every earlier process under it): a
    #: process's batches count on from here.
    env_steps: int = 0

    @property
    def actor_spec(self) -> Dict[str, Any]:
        """The actor architecture (``concerto_sac::ActorSpec`` as JSON)."""
        return json.loads(self.actor_spec_json)


@dataclass
class PolicyDownload:
    """One policy version as ONNX bytes, with its lineage record (JSON)."""

    version: int
    model: bytes
    lineage_json: str = ""


class BenchClient:
    """A connection to one learner. Not shared between threads that reconnect: each of the
    uploader and the policy watcher makes its own with :meth:`reconnect` (gRPC channels are
    thread-safe, but a reconnect replaces the channel)."""

    def __init__(self, config: ConnectionConfig) -> None:
        target, https = config.target()
        self.config = config
        options: List[Tuple[str, Any]] = [
            ("grpc.max_send_message_length", MAX_MESSAGE),
            ("grpc.max_receive_message_length", MAX_MESSAGE),
            ("grpc.keepalive_time_ms", 10_000),
            ("grpc.keepalive_timeout_ms", 10_000),
            ("grpc.initial_reconnect_backoff_ms", 100),
            ("grpc.max_reconnect_backoff_ms", 5_000),
        ]
        if https:
            if config.domain is not None:
                options.append(("grpc.ssl_target_name_override", config.domain))
            creds = grpc.ssl_channel_credentials(root_certificates=config.ca_pem)
            self._channel = grpc.secure_channel(target, creds, options=options)
        else:
            self._channel = grpc.insecure_channel(target, options=options)
        self._metadata: Tuple[Tuple[str, str], ...] = (
            (("authorization", f"Bearer {config.token}"),) if config.token is not None else ()
        )
        self._learner = learner_pb2_grpc.LearnerServiceStub(self._channel)
        self._policy = policy_pb2_grpc.PolicyServiceStub(self._channel)
        self._experiment = experiment_pb2_grpc.ExperimentServiceStub(self._channel)

    # -- lifecycle ---------------------------------------------------------------------------

    def reconnect(self) -> "BenchClient":
        """A new connection with the same configuration (the caller closes the old one)."""
        return BenchClient(self.config)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "BenchClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def wait_connected(self, timeout: Optional[float] = None) -> None:
        """Block until the channel is up, at most ``timeout`` (default: the connect timeout)."""
        t = self.config.connect_timeout if timeout is None else timeout
        try:
            grpc.channel_ready_future(self._channel).result(timeout=t)
        except grpc.FutureTimeoutError as e:
            raise AckTimeout(f"cannot connect to {self.config.url} within {t} s") from e

    # -- calls -------------------------------------------------------------------------------

    def _unary(self, op: str, fn: Callable[..., T], request: Any) -> T:
        try:
            return fn(request, timeout=self.config.rpc_deadline, metadata=self._metadata)
        except grpc.RpcError as e:
            raise rpc_error(op, e) from e

    def register(
        self,
        experiment: str,
        worker_name: Optional[str] = None,
        worker_id: int = 0,
        lease: int = 0,
    ) -> Registration:
        """Register by ``worker_name`` (or, when it is empty/None, the fixed ``worker_id``);
        ``lease`` is the lease this process held before (0: none), so a reconnecting host keeps
        its id and its unsent batches stay valid."""
        r = self._unary(
            "register",
            self._learner.Register,
            learner_pb2.RegisterRequest(
                experiment_id=experiment,
                worker_id=0 if worker_name else worker_id,
                worker_name=worker_name or "",
                lease=lease,
            ),
        )
        if not worker_name and r.worker_id != worker_id:
            raise ProtocolError(f"registered worker id {worker_id}, the learner answered {r.worker_id}")
        return Registration(
            worker_id=r.worker_id,
            lease=r.lease,
            last_sequence=r.last_sequence,
            accepted_transitions=r.accepted_transitions,
            latest_version=r.latest_version,
            observation=ObservationSpec.from_proto(r.observation if r.HasField("observation") else None),
            actor_spec_json=r.actor_spec_json,
            run_config_json=r.run_config_json,
            obs_dim=r.obs_dim,
            act_dim=r.act_dim,
            condition=r.condition,
            finished=r.finished,
            spec=r.spec if r.HasField("spec") else None,
            env_steps=r.env_steps,
        )

    def register_with_retry(
        self,
        experiment: str,
        worker_name: Optional[str] = None,
        worker_id: int = 0,
        max_attempts: int = 62,
        sleep: Callable[[float], None] = time.sleep,
    ) -> Registration:
        """:meth:`register`, retried with :func:`backoff` while the learner is unreachable or
        restoring (about five minutes with the default 62 attempts). A permanent refusal
        (UNAUTHENTICATED, NOT_FOUND, ALREADY_EXISTS, ...) raises at once with the learner's
        message. ``worker_name`` defaults to the host name (``socket.gethostname()``)."""
        if worker_name is None and worker_id == 0:
            worker_name = socket.gethostname()
        attempt = 0
        while True:
            try:
                return self.register(experiment, worker_name, worker_id)
            except ConcertoError as e:
                if e.permanent or attempt + 1 >= max_attempts:
                    raise
                log.info("register: %s; retrying", e)
            sleep(backoff(attempt))
            attempt += 1

    def latest_version(self, experiment: str) -> int:
        """The experiment's latest published policy version (0: none yet). Cheap; poll it."""
        r = self._unary(
            "latest_version",
            self._policy.LatestVersion,
            policy_pb2.LatestVersionRequest(experiment_id=experiment),
        )
        return int(r.version)

    def get_policy_onnx(self, experiment: str, version: int = 0) -> PolicyDownload:
        """Policy ``version`` (0: the latest) as an ONNX model; the chunks' offsets and total are
        checked, so a torn download is a :class:`ProtocolError`, never a corrupt model."""
        req = policy_pb2.GetPolicyRequest(
            experiment_id=experiment, version=version, format=policy_pb2.POLICY_FORMAT_ONNX
        )
        deadline = self.config.rpc_deadline
        try:
            stream = self._policy.GetPolicy(req, timeout=4 * deadline, metadata=self._metadata)
            buf = bytearray()
            got_version, total, lineage = version, None, ""
            for chunk in stream:
                if chunk.format != policy_pb2.POLICY_FORMAT_ONNX:
                    raise ProtocolError(
                        "the learner answered GetPolicy(format = ONNX) with flat weights: it "
                        "does not serve ONNX policies (update the learner)"
                    )
                if chunk.offset != len(buf):
                    raise ProtocolError(f"policy chunk at byte {chunk.offset} after {len(buf)} bytes")
                if chunk.lineage_json:
                    lineage = chunk.lineage_json
                got_version, total = int(chunk.version), int(chunk.total)
                buf.extend(chunk.model)
        except grpc.RpcError as e:
            raise rpc_error("get_policy", e) from e
        if total is None or total != len(buf) or not buf:
            raise ProtocolError(f"policy download incomplete: {len(buf)} of {total} bytes")
        return PolicyDownload(version=got_version, model=bytes(buf), lineage_json=lineage)

    def watch_policy(self, experiment: str, after_version: int) -> "grpc.Future":
        """A stream of newer version numbers (``PolicyVersion``); iterate it, cancel it to end it.
        No deadline: it is long-lived; a dead learner ends it through keep-alive."""
        return self._policy.WatchPolicy(
            policy_pb2.WatchPolicyRequest(experiment_id=experiment, after_version=after_version),
            metadata=self._metadata,
        )

    def push(self, batch: "learner_pb2.TransitionBatch") -> "learner_pb2.PushAck":
        """One batch, unary (the uploader uses :meth:`push_stream`)."""
        return self._unary("push", self._learner.Push, batch)

    def push_stream(self, batches: Iterable["learner_pb2.TransitionBatch"]) -> Iterator["learner_pb2.PushAck"]:
        """Batches in order on one stream, acknowledgements in order (raw grpc iterator; the
        caller maps its errors)."""
        return self._learner.PushStream(iter(batches), metadata=self._metadata)

    def get_experiment(self, experiment: str) -> "experiment_pb2.ExperimentStatus":
        """An experiment's status: state, env steps, versions, the per-worker ledger."""
        return self._unary(
            "get_experiment",
            self._experiment.GetExperiment,
            experiment_pb2.GetExperimentRequest(experiment_id=experiment),
        )


def connect(
    url: str,
    token: Optional[str] = None,
    ca: Union[None, bytes, str, Path] = None,
    domain: Optional[str] = None,
    *,
    token_file: Union[None, str, Path] = None,
    rpc_deadline: float = 10.0,
) -> BenchClient:
    """A client for the learner at ``url`` (``http://host:port``, or ``https://`` with ``ca``).

    ``token`` is sent as ``authorization: Bearer <token>`` on every call (or read from
    ``token_file``, first line). ``ca`` is the PEM (bytes) of the CA that signed the learner's
    certificate, or a path to it; ``domain`` overrides the name checked against it. The channel
    connects lazily: a learner that is away shows as the first call's (retryable) error."""
    if token is not None and token_file is not None:
        raise ConfigError("give token or token_file, not both")
    if token_file is not None:
        token = read_token(token_file)
    ca_pem: Optional[bytes]
    if ca is None or isinstance(ca, bytes):
        ca_pem = ca
    else:
        try:
            ca_pem = Path(ca).read_bytes()
        except OSError as e:
            raise ConfigError(f"cannot read the CA certificate {ca}: {e}") from e
    return BenchClient(
        ConnectionConfig(url=url, token=token, ca_pem=ca_pem, domain=domain, rpc_deadline=rpc_deadline)
    )
