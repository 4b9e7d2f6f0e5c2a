"""An in-process stand-in for the learner's LearnerService and PolicyService, for unit tests of the
client's delivery semantics without the Rust binary. It keeps a ledger like the real one
(``(worker, sequence)`` stored once, a resend at or below the last acknowledged sequence is a
duplicate), checks the bearer token, and can be told to break a stream after storing a batch but
before acknowledging it (the case a kill -9 produces), to stall (take no batch until resumed: a
learner that is away without closing its streams) or to acknowledge slowly (a learner behind)."""

from __future__ import annotations

import threading
import time
from concurrent import futures
from typing import Dict, List, Optional, Tuple

import grpc
import numpy as np
import pytest

from concerto_bench._proto import learner_pb2, learner_pb2_grpc, policy_pb2, policy_pb2_grpc


#: obs_dim of the default spec (n = m = 3, 4 wings).
OBS = 36


def observation_spec() -> learner_pb2.ObservationSpec:
    import math

    deg = math.pi / 180.0
    return learner_pb2.ObservationSpec(
        n_ref=3,
        m_hist=3,
        wings=4,
        frequency_hz=40.0,
        amplitudes_rad=[60.0 * deg] * 4,
        phases_rad=[0.0, 0.0, math.pi, math.pi],
        dt_s=0.0005,
        torque_scale=0.5,
        controller="pid",
        supervisor_deg=60.0,
        supervisor_horizon_s=0.002,
        supervisor_kp=0.48,
        supervisor_kd=7e-4,
    )


class FakeLearner(learner_pb2_grpc.LearnerServiceServicer, policy_pb2_grpc.PolicyServiceServicer):
    def __init__(self, token: Optional[str] = None, obs_dim: int = 36) -> None:
        self.token = token
        self.obs_dim = obs_dim
        self.lock = threading.Lock()
        self.stored: List[Tuple[int, int, int]] = []  # (sequence, count, policy_version)
        #: The rewards of each stored batch, by sequence (tests number their transitions there).
        self.stored_rewards: Dict[int, List[float]] = {}
        #: Every batch taken off a stream, duplicates included, in order.
        self.received: List[int] = []
        self.last_sequence = 0
        self.accepted = 0
        self.duplicates = 0
        self.registrations: List[learner_pb2.RegisterRequest] = []
        #: Break the stream (UNAVAILABLE) right after storing these sequences, unacknowledged.
        self.break_after_store: set = set()
        #: Refuse these sequences as invalid (INVALID_ARGUMENT, nothing stored).
        self.reject_sequences: set = set()
        self.finish_at_sequence: Optional[int] = None
        self.models: Dict[int, bytes] = {}
        self.register_code: Optional[grpc.StatusCode] = None
        #: Cleared: streams take no batch (stall) until it is set again (:meth:`resume`).
        self.flowing = threading.Event()
        self.flowing.set()
        #: Seconds spent on each batch before storing and acknowledging it (a slow learner).
        self.ack_delay = 0.0
        self.server: Optional[grpc.Server] = None
        self.port = 0

    # -- plumbing -----------------------------------------------------------------------------

    def start(self) -> "FakeLearner":
        self.server = grpc.server(futures.ThreadPoolExecutor(max_workers=8))
        learner_pb2_grpc.add_LearnerServiceServicer_to_server(self, self.server)
        policy_pb2_grpc.add_PolicyServiceServicer_to_server(self, self.server)
        self.port = self.server.add_insecure_port("127.0.0.1:0")
        self.server.start()
        return self

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def stop(self) -> None:
        self.flowing.set()  # release stalled handlers: their threads must end with the server
        if self.server is not None:
            self.server.stop(0)

    def stall(self) -> None:
        """Take no batch off any stream until :meth:`resume` (streams stay open, unanswered)."""
        self.flowing.clear()

    def resume(self) -> None:
        self.flowing.set()

    def _wait_flowing(self, context: grpc.ServicerContext) -> bool:
        """Wait while stalled; ``False`` once the client has gone (cancelled its stream)."""
        while not self.flowing.wait(0.05):
            if not context.is_active():
                return False
        return context.is_active()

    def _auth(self, context: grpc.ServicerContext) -> None:
        if self.token is None:
            return
        md = dict(context.invocation_metadata())
        if md.get("authorization") != f"Bearer {self.token}":
            context.abort(grpc.StatusCode.UNAUTHENTICATED, "wrong bearer token")

    # -- LearnerService -------------------------------------------------------------------------

    def Register(self, request, context):  # noqa: N802 (grpc names)
        self._auth(context)
        if self.register_code is not None:
            context.abort(self.register_code, "refused by the test")
        with self.lock:
            self.registrations.append(request)
            return learner_pb2.RegisterResponse(
                obs_dim=self.obs_dim,
                act_dim=4,
                last_sequence=self.last_sequence,
                accepted_transitions=self.accepted,
                latest_version=max(self.models, default=0),
                worker_id=7,
                lease=request.lease or 1234,
                actor_spec_json="{}",
                observation=observation_spec(),
                finished=self.finish_at_sequence is not None and self.last_sequence >= self.finish_at_sequence,
            )

    def PushStream(self, request_iterator, context):  # noqa: N802
        self._auth(context)
        for b in request_iterator:
            if not self._wait_flowing(context):
                return
            if self.ack_delay > 0:
                time.sleep(self.ack_delay)
            with self.lock:
                self.received.append(b.sequence)
                if len(b.obs) != b.count * self.obs_dim or len(b.action) != b.count * 4:
                    context.abort(grpc.StatusCode.INVALID_ARGUMENT, f"batch {b.sequence}: bad sizes")
                if b.sequence in self.reject_sequences:
                    context.abort(grpc.StatusCode.INVALID_ARGUMENT, f"batch {b.sequence}: refused by the test")
                dup = b.sequence <= self.last_sequence
                if dup:
                    self.duplicates += 1
                    accepted = 0
                else:
                    self.stored.append((b.sequence, b.count, b.policy_version))
                    self.stored_rewards[b.sequence] = list(b.reward)
                    self.last_sequence = b.sequence
                    self.accepted += b.count
                    accepted = b.count
                finished = self.finish_at_sequence is not None and b.sequence >= self.finish_at_sequence
                breaking = b.sequence in self.break_after_store
                self.break_after_store.discard(b.sequence)
                ack = learner_pb2.PushAck(
                    worker_id=b.worker_id,
                    sequence=b.sequence,
                    accepted=accepted,
                    duplicate=dup,
                    worker_accepted_transitions=self.accepted,
                    latest_version=max(self.models, default=0),
                    finished=finished,
                )
            if breaking:
                context.abort(grpc.StatusCode.UNAVAILABLE, "the test broke the stream")
            yield ack

    # -- PolicyService ----------------------------------------------------------------------------

    def LatestVersion(self, request, context):  # noqa: N802
        self._auth(context)
        return policy_pb2.LatestVersionResponse(version=max(self.models, default=0))

    def GetPolicy(self, request, context):  # noqa: N802
        self._auth(context)
        v = request.version or max(self.models, default=0)
        if v not in self.models:
            context.abort(grpc.StatusCode.NOT_FOUND, f"no version {v}")
        model = self.models[v]
        chunk = 1000
        for off in range(0, len(model), chunk):
            yield policy_pb2.PolicyChunk(
                version=v,
                total=len(model),
                offset=off,
                model=model[off : off + chunk],
                format=policy_pb2.POLICY_FORMAT_ONNX,
                lineage_json="{}" if off == 0 else "",
            )

    def WatchPolicy(self, request, context):  # noqa: N802
        context.abort(grpc.StatusCode.UNIMPLEMENTED, "no watch here: poll")


def tiny_onnx(scale: float) -> bytes:
    """An ONNX actor of the learner's signature (obs_dim 36): mean = scale·obs[:, :4], log_std = -1."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    obs = helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", OBS])
    outs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["batch", 4]) for n in ("action", "mean", "log_std")]
    w = np.zeros((OBS, 4), np.float32)
    w[:4, :4] = np.eye(4, dtype=np.float32) * scale
    nodes = [
        helper.make_node("MatMul", ["obs", "W"], ["mean"]),
        helper.make_node("Tanh", ["mean"], ["action"]),
        helper.make_node("Mul", ["mean", "Z"], ["zeros"]),
        helper.make_node("Add", ["zeros", "L"], ["log_std"]),
    ]
    inits = [
        helper.make_tensor("W", TensorProto.FLOAT, w.shape, w.flatten().tolist()),
        helper.make_tensor("Z", TensorProto.FLOAT, [1], [0.0]),
        helper.make_tensor("L", TensorProto.FLOAT, [1], [-1.0]),
    ]
    g = helper.make_graph(nodes, "actor", [obs], outs, inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m.SerializeToString()
