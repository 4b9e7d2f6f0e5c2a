"""Cutting the host's stream of transitions into upload batches, as ``concerto_policy::Batcher``
does: at most ``size`` transitions per batch, all chosen by one policy version (the protocol's
``policy_version`` is per batch, and the learner's version-lag figures rely on it), each batch
carrying the run metrics as they were when it was cut."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

import numpy as np

from .errors import ConfigError
from .metrics import Progress, RunMetrics


@dataclass
class Transition:
    """One (s, a, r, s', done) of a policy slot, and the version that chose ``action``."""

    obs: np.ndarray
    action: np.ndarray
    reward: float
    next_obs: np.ndarray
    done: bool
    policy_version: int


@dataclass
class Batch:
    """Transitions of one policy version, with the host's metrics at the cut."""

    transitions: List[Transition]
    policy_version: int
    avg_reward: Optional[float]
    env_steps: int
    progress: Progress = field(default_factory=Progress)

    def __len__(self) -> int:
        return len(self.transitions)


class Batcher:
    """Takes transitions one at a time; cuts a batch when ``size`` are held or when the policy
    version changes (the held ones go out before the first transition of the new version)."""

    def __init__(self, size: int) -> None:
        if size < 1:
            raise ConfigError(f"batch size must be >= 1, got {size}")
        self.size = size
        self._held: List[Transition] = []

    def __len__(self) -> int:
        return len(self._held)

    def push(self, t: Transition, metrics: RunMetrics) -> Optional[Batch]:
        """Add ``t``; the batch this cut, if any. At most one batch per call: a version change
        cuts the held transitions and starts the next batch with ``t``."""
        cut = None
        if self._held and self._held[0].policy_version != t.policy_version:
            cut = self._cut(metrics)
        self._held.append(t)
        if cut is None and len(self._held) >= self.size:
            return self._cut(metrics)
        return cut

    def flush(self, metrics: RunMetrics) -> Optional[Batch]:
        """The held transitions as a final batch (``None`` if there are none)."""
        return self._cut(metrics)

    def _cut(self, m: RunMetrics) -> Optional[Batch]:
        if not self._held:
            return None
        held, self._held = self._held, []
        return Batch(
            transitions=held,
            policy_version=held[0].policy_version,
            avg_reward=m.avg(),
            env_steps=m.env_steps,
            progress=m.progress(),
        )
