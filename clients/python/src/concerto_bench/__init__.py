"""concerto_bench: the bench-host client of the concerto learner.

A host next to a real bench runs its 2 kHz control loop and, with this package:

- registers with the learner (:func:`connect`, :meth:`BenchClient.register_with_retry`) and gets
  its worker id, lease, last acknowledged sequence and the :class:`ObservationSpec`;
- builds the policy's observation exactly as the Rust workers do (:class:`ObservationBuilder`),
  flies the same classical partner (:class:`ClassicalController`) and guards the bench with the
  same rule (:class:`SafetySupervisor`), all from the spec alone;
- runs the latest published policy locally as ONNX (:class:`PolicyWatcher`, :class:`OnnxPolicy`,
  :class:`PolicySlot`), swapped between slots;
- uploads its transitions in a background thread with at-least-once delivery and exactly-once
  storage (:class:`Uploader`).
"""

from .batcher import Batch, Batcher, Transition
from .classical import ClassicalController
from .connection import (
    BenchClient,
    ConnectionConfig,
    PolicyDownload,
    Registration,
    backoff,
    connect,
    read_token,
)
from .errors import (
    AckTimeout,
    ConcertoError,
    ConfigError,
    LearnerTooOld,
    PermanentError,
    PermanentRpcError,
    PolicyError,
    ProtocolError,
    RetryableError,
    RetryableRpcError,
    RpcError,
    SequenceExhausted,
    UploadFailed,
    WorkerIdChanged,
)
from .metrics import AVG_WINDOW, Progress, RunMetrics
from .observation import DAMAGE_LIMIT_RAD, DEG, ObservationBuilder, ObservationSpec, Reference
from .policy import OnnxPolicy, PolicySlot, PolicyWatcher
from .sequence import Sequencer
from .supervisor import SafetySupervisor
from .trace import Trace
from .uploader import UploadConfig, Uploader, UploadStatus

__version__ = "0.1.0"

__all__ = [
    "AVG_WINDOW",
    "AckTimeout",
    "Batch",
    "Batcher",
    "BenchClient",
    "ClassicalController",
    "ConcertoError",
    "ConfigError",
    "ConnectionConfig",
    "DAMAGE_LIMIT_RAD",
    "DEG",
    "LearnerTooOld",
    "ObservationBuilder",
    "ObservationSpec",
    "OnnxPolicy",
    "PermanentError",
    "PermanentRpcError",
    "PolicyDownload",
    "PolicyError",
    "PolicySlot",
    "PolicyWatcher",
    "Progress",
    "ProtocolError",
    "Reference",
    "Registration",
    "RetryableError",
    "RetryableRpcError",
    "RpcError",
    "RunMetrics",
    "SafetySupervisor",
    "SequenceExhausted",
    "Sequencer",
    "Trace",
    "Transition",
    "UploadConfig",
    "UploadFailed",
    "UploadStatus",
    "Uploader",
    "WorkerIdChanged",
    "backoff",
    "connect",
    "read_token",
]
