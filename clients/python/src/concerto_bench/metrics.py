"""A run's score from per-step costs, as ``concerto_policy::RunMetrics`` scores it, so the
learner shows this host's progress on the same scale as a Rust worker's: eq (99)'s running
average of r = ¼Σ|E_i| over the last 2000 steps, its best full-window value, the first and last
500 steps' mean |E| in degrees, damage events (|E| > 90°) and terminations.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Deque, Optional, Sequence

from .observation import DAMAGE_LIMIT_RAD, DEG

#: Window of the running average (eq 99), env steps.
AVG_WINDOW = 2000
#: Steps of the first/last tracking-error figures.
EDGE_STEPS = 500


@dataclass(frozen=True)
class Progress:
    """A snapshot of :class:`RunMetrics`, as a batch carries it (``BenchProgress``)."""

    best_avg_reward: Optional[float] = None
    steps_to_target: Optional[int] = None
    first500_mean_abs_error_deg: Optional[float] = None
    last500_mean_abs_error_deg: Optional[float] = None
    damage_events: int = 0
    terminations: int = 0


class RunMetrics:
    """Accumulates :meth:`record` per env step. ``target`` is the paper's PID+RL cost for the
    condition, if the host knows it (for ``steps_to_target``)."""

    def __init__(self, target: Optional[float] = None) -> None:
        self._window: Deque[float] = deque()
        self._window_sum = 0.0
        self.env_steps = 0
        self.best_avg: Optional[float] = None
        self.steps_to_target: Optional[int] = None
        self._target = target
        self._first_sum = 0.0
        self._first_n = 0
        self._last: Deque[float] = deque(maxlen=EDGE_STEPS)
        self.terminations = 0
        self.damage_events = 0

    def record(self, cost: float, errors: Sequence[float], terminated: bool) -> None:
        """One env step: its cost r (rad), the tracking errors after it (rad), termination."""
        self.env_steps += 1
        if len(self._window) == AVG_WINDOW:
            self._window_sum -= self._window.popleft()
        self._window.append(cost)
        self._window_sum += cost
        if len(self._window) == AVG_WINDOW:
            avg = self._window_sum / len(self._window)
            if self.best_avg is None or avg < self.best_avg:
                self.best_avg = avg
            if self.steps_to_target is None and self._target is not None and avg < self._target:
                self.steps_to_target = self.env_steps
        mean_abs_deg = sum(abs(e) for e in errors) / 4.0 / DEG
        if self._first_n < EDGE_STEPS:
            self._first_sum += mean_abs_deg
            self._first_n += 1
        self._last.append(mean_abs_deg)
        if terminated:
            self.terminations += 1
        if any(abs(e) > DAMAGE_LIMIT_RAD for e in errors):
            self.damage_events += 1

    def avg(self) -> Optional[float]:
        """The running average over the last 2000 steps (fewer at the start); ``None`` before
        the first step (sent as "unset", never as a perfect 0.0)."""
        return self._window_sum / len(self._window) if self._window else None

    def first500(self) -> Optional[float]:
        return self._first_sum / self._first_n if self._first_n else None

    def last500(self) -> Optional[float]:
        return sum(self._last) / len(self._last) if self._last else None

    def progress(self) -> Progress:
        return Progress(
            best_avg_reward=self.best_avg,
            steps_to_target=self.steps_to_target,
            first500_mean_abs_error_deg=self.first500(),
            last500_mean_abs_error_deg=self.last500(),
            damage_events=self.damage_events,
            terminations=self.terminations,
        )
