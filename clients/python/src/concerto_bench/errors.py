"""The client's errors: one hierarchy, split by what the caller should do about them.

Mirrors ``concerto-client``'s ``ClientError::is_permanent``: a *permanent* error is a refusal
that retrying cannot fix (bad credentials, unknown experiment, a worker name held by another
live process, ...), so the host must stop and show the learner's message; a *retryable* error is
a learner that is away (restarting, unreachable, slow), so the client backs off and tries again.
"""

from __future__ import annotations

from typing import Optional

import grpc

#: gRPC codes that retrying cannot fix (``concerto-client``'s ``is_permanent_code``).
PERMANENT_CODES = frozenset(
    {
        grpc.StatusCode.NOT_FOUND,
        grpc.StatusCode.INVALID_ARGUMENT,
        grpc.StatusCode.FAILED_PRECONDITION,
        grpc.StatusCode.RESOURCE_EXHAUSTED,
        grpc.StatusCode.UNAUTHENTICATED,
        grpc.StatusCode.PERMISSION_DENIED,
        grpc.StatusCode.ALREADY_EXISTS,
        grpc.StatusCode.UNIMPLEMENTED,
    }
)


class ConcertoError(Exception):
    """Base of every error this package raises on purpose."""

    #: Whether retrying the same thing can succeed later (overridden by the two branches).
    permanent: bool = False


class PermanentError(ConcertoError):
    """Retrying cannot fix this: stop and report it."""

    permanent = True


class RetryableError(ConcertoError):
    """The learner is away or slow: back off and try again."""

    permanent = False


class ConfigError(PermanentError):
    """A bad client configuration (URL, TLS material, token file, batch size, ...)."""


class ProtocolError(RetryableError):
    """The learner sent something that does not fit the protocol (e.g. a torn policy download).

    Retryable, as in the Rust client: a download cut short is retried."""


class LearnerTooOld(PermanentError):
    """The learner does not serve something this client needs (ObservationSpec, ONNX policies)."""


class WorkerIdChanged(PermanentError):
    """On re-registration the learner gave this worker name another id (its data directory was
    replaced): this upload's sequence numbers no longer mean anything there."""


class SequenceExhausted(PermanentError):
    """Every batch sequence number up to 2**64 - 1 has been used; numbers never wrap (a wrapped
    number would be acknowledged as a duplicate and dropped). Upload under another worker."""

    def __init__(self, worker_id: int) -> None:
        super().__init__(f"worker {worker_id}: batch sequence numbers exhausted (2**64 - 1 used)")
        self.worker_id = worker_id


class AckTimeout(RetryableError):
    """No acknowledgement (or policy chunk) within the deadline."""


class PolicyError(ConcertoError):
    """An ONNX policy that does not fit the experiment (input/output names or shapes)."""

    permanent = True


class UploadFailed(PermanentError):
    """The uploader stopped on a permanent error; ``__cause__`` is that error. Raised to the
    control loop at its next hand-over so that a dead upload is never mistaken for a slow one."""


class RpcError(ConcertoError):
    """The learner answered a call with a non-OK gRPC status."""

    def __init__(self, op: str, code: grpc.StatusCode, message: str) -> None:
        super().__init__(f"{op}: {code.name}: {message}")
        self.op = op
        self.code = code
        self.message = message


class PermanentRpcError(RpcError, PermanentError):
    """A refusal retrying cannot fix (see :data:`PERMANENT_CODES`)."""


class RetryableRpcError(RpcError, RetryableError):
    """``UNAVAILABLE``, ``DEADLINE_EXCEEDED``, ...: the learner is away; retry with backoff."""


def rpc_error(op: str, e: grpc.RpcError) -> RpcError:
    """The right :class:`RpcError` subclass for a grpc exception raised by call ``op``."""
    code: Optional[grpc.StatusCode] = None
    details = ""
    if isinstance(e, grpc.Call):
        code = e.code()
        details = e.details() or ""
    if code is None:
        code = grpc.StatusCode.UNKNOWN
        details = details or str(e)
    cls = PermanentRpcError if code in PERMANENT_CODES else RetryableRpcError
    return cls(op, code, details)
