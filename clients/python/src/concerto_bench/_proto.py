"""The generated protocol modules (``concerto.v1``), under one stable name.

They are generated at build time by ``setup.py`` into ``concerto_bench._generated`` (never
committed). Importing them here gives the rest of the package ``from ._proto import learner_pb2``
and one clear error when the package was not built (e.g. run from the source tree).
"""

from __future__ import annotations

try:
    from ._generated.concerto.v1 import (  # noqa: F401  (re-exported)
        experiment_pb2,
        experiment_pb2_grpc,
        learner_pb2,
        learner_pb2_grpc,
        policy_pb2,
        policy_pb2_grpc,
    )
except ImportError as e:  # pragma: no cover - only when the package was not built
    raise ImportError(
        "concerto_bench's gRPC stubs are missing: they are generated when the package is built. "
        "Install it with `pip install ./clients/python` (or `pip install -e ./clients/python`) "
        f"from the repository root. ({e})"
    ) from e

__all__ = [
    "experiment_pb2",
    "experiment_pb2_grpc",
    "learner_pb2",
    "learner_pb2_grpc",
    "policy_pb2",
    "policy_pb2_grpc",
]
