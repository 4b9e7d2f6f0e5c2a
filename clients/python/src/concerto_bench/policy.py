"""The local policy: an ONNX model run with onnxruntime, kept at the learner's latest version
without the control loop ever waiting on the network.

The learner exports each published version as ONNX (``GetPolicy(format = ONNX)``): input ``obs``
float32 [batch, obs_dim]; outputs ``action`` = tanh(mean) (deterministic), ``mean`` and
``log_std`` (already squashed to [log_std_min, log_std_max]), float32 [batch, act_dim]. The
stochastic action SAC explores with is tanh(mean + exp(log_std)·ε), ε ~ N(0, I).

A :class:`PolicyWatcher` thread downloads new versions and builds their inference sessions (tens
of milliseconds: never on the control thread); the control loop reads :meth:`PolicySlot.current`
— one attribute read, no lock — at the start of a policy slot, so a policy is swapped between
slots, never during one.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple, Union

import grpc
import numpy as np
import onnxruntime as ort

from .connection import BenchClient, ConnectionConfig, backoff
from .errors import ConcertoError, PolicyError, ProtocolError, rpc_error

log = logging.getLogger("concerto_bench.policy")

OUTPUTS = ("action", "mean", "log_std")


class OnnxPolicy:
    """One policy version, ready to act. Not shared between threads while acting."""

    def __init__(
        self,
        model: Union[bytes, str, Path],
        version: int = 0,
        obs_dim: Optional[int] = None,
        act_dim: int = 4,
        threads: int = 1,
        rng: Optional[np.random.Generator] = None,
    ) -> None:
        """``model``: ONNX bytes or a path. ``obs_dim``/``act_dim`` are checked against the
        model's signature when given (a model from another experiment is refused here, not by
        a shape error in the middle of a control slot). One intra-op thread by default: the batch
        is one observation, and more threads would only compete with the control loop."""
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        src = model if isinstance(model, bytes) else str(model)
        try:
            self.session = ort.InferenceSession(src, sess_options=so, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own (non-exported) exception types
            raise PolicyError(f"policy version {version}: onnxruntime cannot load the model: {e}") from e
        self.version = version
        inputs = self.session.get_inputs()
        names = [o.name for o in self.session.get_outputs()]
        if len(inputs) != 1 or inputs[0].name != "obs":
            raise PolicyError(f"policy version {version}: expected one input `obs`, got {[i.name for i in inputs]}")
        missing = [n for n in OUTPUTS if n not in names]
        if missing:
            raise PolicyError(f"policy version {version}: outputs {missing} missing (has {names})")
        shape = inputs[0].shape
        model_obs = shape[1] if len(shape) == 2 and isinstance(shape[1], int) else None
        if obs_dim is not None and model_obs is not None and model_obs != obs_dim:
            raise PolicyError(f"policy version {version} takes obs_dim {model_obs}, the experiment has {obs_dim}")
        self.obs_dim: Optional[int] = obs_dim if obs_dim is not None else model_obs
        self.act_dim = act_dim
        self._rng = rng if rng is not None else np.random.default_rng()

    def run(self, obs: np.ndarray) -> Dict[str, np.ndarray]:
        """All three outputs for a batch of observations [batch, obs_dim]."""
        x = np.ascontiguousarray(np.asarray(obs, dtype=np.float32))
        if x.ndim == 1:
            x = x[None, :]
        outs = self.session.run(list(OUTPUTS), {"obs": x})
        return dict(zip(OUTPUTS, outs))

    def act_batch(
        self, obs: np.ndarray, stochastic: bool = False, rng: Optional[np.random.Generator] = None
    ) -> np.ndarray:
        """Actions for a batch [batch, obs_dim] → float32 [batch, act_dim], in [-1, 1]."""
        o = self.run(obs)
        if not stochastic:
            return o["action"].astype(np.float32, copy=False)
        g = rng if rng is not None else self._rng
        mean, log_std = o["mean"], o["log_std"]
        eps = g.standard_normal(mean.shape).astype(np.float32)
        return np.tanh(mean + np.exp(log_std) * eps).astype(np.float32)

    def act(
        self, obs: np.ndarray, stochastic: bool = False, rng: Optional[np.random.Generator] = None
    ) -> np.ndarray:
        """One action float32 [act_dim]: tanh(mean), or with ``stochastic`` a sample
        tanh(mean + exp(log_std)·ε) drawn from ``rng`` (default: the policy's own generator)."""
        return self.act_batch(np.asarray(obs, dtype=np.float32).reshape(1, -1), stochastic, rng)[0]


class PolicySlot:
    """Where the watcher leaves the newest policy for the control loop.

    :meth:`current` is a single attribute read of an immutable tuple (atomic in CPython): the
    control loop never takes a lock, and a put never tears what the loop reads."""

    def __init__(self) -> None:
        self._current: Optional[Tuple[OnnxPolicy, int]] = None
        self._put_lock = threading.Lock()
        self._arrived = threading.Event()

    def current(self) -> Optional[Tuple[OnnxPolicy, int]]:
        """``(policy, version)``, or ``None`` before the first one arrived."""
        return self._current

    @property
    def version(self) -> int:
        c = self._current
        return c[1] if c is not None else 0

    def put(self, policy: OnnxPolicy, version: int) -> bool:
        """Offer a policy; kept only if newer than the current one."""
        with self._put_lock:
            if self._current is not None and self._current[1] >= version:
                return False
            self._current = (policy, version)
        self._arrived.set()
        return True

    def wait(self, timeout: Optional[float] = None) -> bool:
        """Block until a first policy is here (``False`` on timeout)."""
        return self._arrived.wait(timeout)


class PolicyWatcher:
    """Keeps ``slot`` at the experiment's latest version, in a background thread.

    It follows ``WatchPolicy`` (the learner pushes each new version number); a learner that does
    not serve it (``UNIMPLEMENTED``) is polled with ``LatestVersion`` every ``poll_period`` s or
    when :meth:`wake` is called (e.g. by an acknowledgement that announces a newer version). Each
    new version is downloaded as ONNX and built into an :class:`OnnxPolicy` here, off the control
    thread. A dropped stream or a restarting learner is retried with jittered backoff; a
    permanent refusal (bad token, unknown experiment) stops the watcher and is kept in
    :attr:`error`. A version whose model does not fit the experiment is logged, counted in
    :attr:`rejected_versions` and skipped."""

    def __init__(
        self,
        config: ConnectionConfig,
        experiment: str,
        slot: PolicySlot,
        obs_dim: int,
        act_dim: int = 4,
        poll_period: float = 1.0,
        on_policy: Optional[Callable[[int], None]] = None,
        rng_seed: Optional[int] = None,
    ) -> None:
        self.config = config
        self.experiment = experiment
        self.slot = slot
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.poll_period = poll_period
        self.on_policy = on_policy
        self.versions_downloaded: List[int] = []
        self.rejected_versions: List[int] = []
        self.error: Optional[ConcertoError] = None
        self.polling = False
        self._seed = np.random.SeedSequence(rng_seed)
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._stream: Optional[grpc.Future] = None
        self._lock = threading.Lock()
        self._thread: Optional[threading.Thread] = None

    def start(self) -> "PolicyWatcher":
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="concerto-policy", daemon=True)
            self._thread.start()
        return self

    def wake(self) -> None:
        """Look for a new version now (polling mode; the stream needs no wake-up)."""
        self._wake.set()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._wake.set()
        with self._lock:
            if self._stream is not None:
                self._stream.cancel()
        if self._thread is not None:
            self._thread.join(timeout)

    def fetch(self, client: BenchClient, version: int = 0) -> int:
        """Download ``version`` (0: the latest), build it, offer it to the slot; its version.
        Called by the thread; usable directly for a first policy before :meth:`start`."""
        d = client.get_policy_onnx(self.experiment, version)
        if d.version <= self.slot.version:
            return d.version
        rng = np.random.default_rng(self._seed.spawn(1)[0])
        try:
            p = OnnxPolicy(d.model, d.version, self.obs_dim, self.act_dim, rng=rng)
        except PolicyError as e:
            log.error("%s; skipped", e)
            self.rejected_versions.append(d.version)
            return d.version
        if self.slot.put(p, d.version):
            self.versions_downloaded.append(d.version)
            log.debug("policy version %d in the slot", d.version)
            if self.on_policy is not None:
                self.on_policy(d.version)
        return d.version

    def _run(self) -> None:
        attempt = 0
        client = BenchClient(self.config)
        try:
            while not self._stop.is_set():
                try:
                    if self.polling:
                        self._poll_once(client)
                    else:
                        self._follow(client)
                    attempt = 0
                except ConcertoError as e:
                    if getattr(e, "code", None) == grpc.StatusCode.UNIMPLEMENTED and not self.polling:
                        log.info("the learner has no WatchPolicy; polling LatestVersion")
                        self.polling = True
                        continue
                    if e.permanent:
                        log.error("policy watcher stopped: %s", e)
                        self.error = e
                        return
                    if self._stop.is_set():
                        return
                    log.info("policy watcher: %s; retrying", e)
                    self._stop.wait(backoff(attempt))
                    attempt += 1
                    client.close()
                    client = BenchClient(self.config)
        finally:
            client.close()

    def _follow(self, client: BenchClient) -> None:
        """One WatchPolicy stream, until it ends (then the caller backs off and reconnects)."""
        stream = client.watch_policy(self.experiment, self.slot.version)
        with self._lock:
            if self._stop.is_set():
                return
            self._stream = stream
        try:
            for pv in stream:
                if self._stop.is_set():
                    return
                if pv.version > self.slot.version:
                    self.fetch(client, 0)
        except grpc.RpcError as e:
            if self._stop.is_set():
                return
            raise rpc_error("watch_policy", e) from e
        finally:
            with self._lock:
                self._stream = None
        # A stream that ends without an error: reconnect after a backoff.
        raise ProtocolError("the WatchPolicy stream ended")

    def _poll_once(self, client: BenchClient) -> None:
        v = client.latest_version(self.experiment)
        if v > self.slot.version:
            self.fetch(client, v)
        self._wake.wait(self.poll_period)
        self._wake.clear()
