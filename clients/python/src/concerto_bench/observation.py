"""The observation of eqs (95)–(97), built exactly as the Rust ``ObservationBuilder`` builds it.

Why exactly: the learner trains on observations from Rust workers and from this host side by
side, and the policy it publishes was trained on the Rust encoding. So every operation below is
the Rust one, in the Rust order, in float64, cast to float32 only at the end
(``(r[i] / amplitudes[i]) as f32``): ``crates/concerto-rollout/src/observation.rs`` and
``crates/concerto-plant/src/reference.rs``. ``math.sin`` is used rather than ``numpy.sin``
because it is the C library's ``sin``, the one Rust's ``f64::sin`` calls on Linux; numpy may use
its own vectorised kernels.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Deque, List, Optional, Sequence, Tuple

import numpy as np

from .errors import LearnerTooOld, ProtocolError

#: One degree in radians (``concerto_plant::DEG``).
DEG: float = math.pi / 180.0
#: |E| beyond which a step is a damage event / terminates the episode (§3.5): 90°.
DAMAGE_LIMIT_RAD: float = math.pi / 2.0

PerWing = Tuple[float, float, float, float]


@dataclass(frozen=True)
class ObservationSpec:
    """What the learner says about the observation, the action scale and the supervisor
    (``RegisterResponse.observation``)."""

    n_ref: int
    m_hist: int
    wings: int
    frequency_hz: float
    amplitudes_rad: Tuple[float, ...]
    phases_rad: Tuple[float, ...]
    dt_s: float
    torque_scale: float
    controller: str
    supervisor_deg: Optional[float]
    supervisor_horizon_s: float
    supervisor_kp: float
    supervisor_kd: float
    #: N of the angle filter (docs/bench-host.md §3): the angle history keeps φ_ref − Ê, Ê an
    #: exponential average of the tracking error with weight 1/N. ``None``: raw angles.
    angle_filter_slots: Optional[int] = None
    #: N of the classical partner's derivative filter (docs/bench-host.md §2): the host's PID
    #: acts with D on d ← d + (dE/dt − d)/N. ``None``: Table 2's plain PID.
    classical_derivative_filter: Optional[int] = None
    #: The supervisor's threshold in radians, the unit of its comparison (``supervisor_deg``
    #: converted by the learner, so that a host compares against the very same float).
    supervisor_rad: Optional[float] = None
    #: The classical partner's gains on E (rad), N·m/rad, N·m/(rad·s), N·m·s/rad: Table 2's for
    #: ``pid``, 0 for a term the partner lacks (``pi``: no D, ``pd``: no I), all 0 for ``none``.
    classical_kp: float = 0.0
    classical_ki: float = 0.0
    classical_kd: float = 0.0
    #: The partner's own period, s (it updates every second slot).
    classical_period_s: float = 0.0
    #: |u| ≤ this, N·m, on the partner's output; ``None``: no clamp.
    classical_clamp_nm: Optional[float] = None

    @property
    def obs_dim(self) -> int:
        """4·(n + 2m): n references, m angles and m torques per wing."""
        return self.wings * (self.n_ref + 2 * self.m_hist)

    @property
    def omega(self) -> float:
        """2π·f, computed as ``Condition::omega`` computes it (``2.0 * PI * f``)."""
        return 2.0 * math.pi * self.frequency_hz

    def is_policy_slot(self, step: int) -> bool:
        """Whether slot ``step`` belongs to the policy: the odd slots when interleaved with a
        classical partner (``Schedule::Interleaved``), every slot without one (``PolicyOnly``)."""
        return self.controller == "none" or step % 2 == 1

    def validate(self) -> None:
        """Refuse a spec this client cannot build observations from (clear message, not NaNs)."""
        problems: List[str] = []
        if self.wings != 4:
            problems.append(f"wings = {self.wings}, this client drives 4")
        if len(self.amplitudes_rad) != self.wings or len(self.phases_rad) != self.wings:
            problems.append(
                f"{len(self.amplitudes_rad)} amplitudes and {len(self.phases_rad)} phases "
                f"for {self.wings} wings"
            )
        if any(a == 0.0 or not math.isfinite(a) for a in self.amplitudes_rad):
            problems.append(f"amplitudes_rad {self.amplitudes_rad} must be finite and non-zero")
        if not (self.torque_scale > 0.0 and math.isfinite(self.torque_scale)):
            problems.append(f"torque_scale {self.torque_scale} must be positive")
        if not (self.dt_s > 0.0):
            problems.append(f"dt_s {self.dt_s} must be positive")
        if self.n_ref < 1 or self.m_hist < 1:
            problems.append(f"n_ref {self.n_ref} and m_hist {self.m_hist} must be >= 1")
        if self.angle_filter_slots is not None and self.angle_filter_slots < 1:
            problems.append(f"angle_filter_slots {self.angle_filter_slots} must be >= 1")
        if self.classical_derivative_filter is not None and self.classical_derivative_filter < 1:
            problems.append(
                f"classical_derivative_filter {self.classical_derivative_filter} must be >= 1"
            )
        if problems:
            raise ProtocolError("unusable ObservationSpec: " + "; ".join(problems))

    @classmethod
    def from_proto(cls, m: object) -> "ObservationSpec":
        """From a ``concerto.v1.ObservationSpec``; a learner that sends none is too old."""
        if m is None or getattr(m, "wings", 0) == 0:
            raise LearnerTooOld(
                "the learner's RegisterResponse carries no ObservationSpec: it is older than "
                "this client (update the learner)"
            )

        def optional(field: str, conv: Callable[[Any], Any]) -> Any:
            """A proto3 `optional` field: its value, or None when unset."""
            return conv(getattr(m, field)) if m.HasField(field) else None  # type: ignore[attr-defined]

        spec = cls(
            n_ref=int(m.n_ref),  # type: ignore[attr-defined]
            m_hist=int(m.m_hist),  # type: ignore[attr-defined]
            wings=int(m.wings),  # type: ignore[attr-defined]
            frequency_hz=float(m.frequency_hz),  # type: ignore[attr-defined]
            amplitudes_rad=tuple(float(a) for a in m.amplitudes_rad),  # type: ignore[attr-defined]
            phases_rad=tuple(float(p) for p in m.phases_rad),  # type: ignore[attr-defined]
            dt_s=float(m.dt_s),  # type: ignore[attr-defined]
            torque_scale=float(m.torque_scale),  # type: ignore[attr-defined]
            controller=str(m.controller),  # type: ignore[attr-defined]
            supervisor_deg=optional("supervisor_deg", float),
            supervisor_horizon_s=float(m.supervisor_horizon_s),  # type: ignore[attr-defined]
            supervisor_kp=float(m.supervisor_kp),  # type: ignore[attr-defined]
            supervisor_kd=float(m.supervisor_kd),  # type: ignore[attr-defined]
            angle_filter_slots=optional("angle_filter_slots", int),
            classical_derivative_filter=optional("classical_derivative_filter", int),
            supervisor_rad=optional("supervisor_rad", float),
            classical_kp=float(m.classical_kp),  # type: ignore[attr-defined]
            classical_ki=float(m.classical_ki),  # type: ignore[attr-defined]
            classical_kd=float(m.classical_kd),  # type: ignore[attr-defined]
            classical_period_s=float(m.classical_period_s),  # type: ignore[attr-defined]
            classical_clamp_nm=optional("classical_clamp_nm", float),
        )
        spec.validate()
        return spec


class Reference:
    """The CPG reference of eq (1): φ_ref,i(t) = A_i·sin(ω t + ϕ_i), as ``Reference`` in Rust."""

    def __init__(self, spec: ObservationSpec) -> None:
        self.amplitudes: Tuple[float, ...] = spec.amplitudes_rad
        self.phases: Tuple[float, ...] = spec.phases_rad
        self.omega: float = spec.omega
        self.dt: float = spec.dt_s

    def time(self, step: int) -> float:
        """t_k = k·dt (``step as f64 * DT``)."""
        return float(step) * self.dt

    def angles(self, t: float) -> List[float]:
        """φ_ref at ``t`` seconds, rad."""
        w = self.omega
        return [a * math.sin(w * t + p) for a, p in zip(self.amplitudes, self.phases)]

    def rates(self, t: float) -> List[float]:
        """dφ_ref/dt at ``t``, rad/s (``A·ω·cos(ω t + ϕ)``, in that order)."""
        w = self.omega
        return [a * w * math.cos(w * t + p) for a, p in zip(self.amplitudes, self.phases)]

    def errors(self, step: int, phi: Sequence[float]) -> List[float]:
        """Tracking errors E_i = φ_ref,i(t_k) − φ_i."""
        r = self.angles(self.time(step))
        return [r[i] - float(phi[i]) for i in range(len(r))]


class ObservationBuilder:
    """Keeps the history a policy observes; :meth:`record` after every 0.5 ms step,
    :meth:`build` at the start of a policy slot. The twin of the Rust ``ObservationBuilder``."""

    def __init__(self, spec: ObservationSpec) -> None:
        spec.validate()
        self.spec = spec
        self.reference = Reference(spec)
        self._abs_amplitudes: Tuple[float, ...] = tuple(abs(a) for a in spec.amplitudes_rad)
        self._angles: Deque[Tuple[float, ...]] = deque()
        self._torques: Deque[Tuple[float, ...]] = deque()
        self._smoothed_error: Optional[Tuple[float, ...]] = None
        self.reset((0.0,) * spec.wings)

    def reset(self, phi0: Sequence[float]) -> None:
        """Forget the history (a new episode): m copies of the rest angle ``phi0``, zero torques."""
        m = self.spec.m_hist
        rest = self._per_wing(phi0, "phi0")
        self._angles = deque([rest] * m, maxlen=m)
        self._torques = deque([(0.0,) * self.spec.wings] * m, maxlen=m)
        self._smoothed_error = None

    def record(
        self,
        torque: Sequence[float],
        phi_after: Sequence[float],
        error_after: Optional[Sequence[float]] = None,
    ) -> None:
        """A completed step: the torque that acted over it (N·m), the angle measured after it
        (rad) and, when the spec has an angle filter, the tracking error of that measurement
        (``Reference.errors(step + 1, phi_after)``). Both go to the front; the oldest falls off
        the back (``maxlen``).

        With the filter of N slots the history keeps ``phi + (E - Ê)``, Ê ← Ê + (E − Ê)/N (Ê
        starts at the episode's first E), in the Rust order of operations."""
        self._torques.appendleft(self._per_wing(torque, "torque"))
        phi = self._per_wing(phi_after, "phi_after")
        n = self.spec.angle_filter_slots
        if n is not None:
            if error_after is None:
                raise ValueError(
                    f"this spec filters the angles (angle_filter_slots = {n}): "
                    "record needs error_after, the tracking error after the step"
                )
            e = self._per_wing(error_after, "error_after")
            w = 1.0 / float(n)
            h = self._smoothed_error
            e_hat = e if h is None else tuple(h[i] + (e[i] - h[i]) * w for i in range(len(e)))
            self._smoothed_error = e_hat
            phi = tuple(phi[i] + (e[i] - e_hat[i]) for i in range(len(phi)))
        self._angles.appendleft(phi)

    def build(self, step: int) -> np.ndarray:
        """The observation at the start of step ``step`` (float32, length 4·(n+2m)): references
        at t_{k+1}..t_{k+n}, the last m angles, then the last m torques, most recent first."""
        s = self.spec
        amp = self._abs_amplitudes
        out: List[float] = []
        for j in range(1, s.n_ref + 1):
            r = self.reference.angles(float(step + j) * s.dt_s)
            out.extend(r[i] / amp[i] for i in range(s.wings))
        for a in self._angles:
            out.extend(a[i] / amp[i] for i in range(s.wings))
        ts = s.torque_scale
        for t in self._torques:
            out.extend(u / ts for u in t)
        # numpy's float64 -> float32 conversion rounds to nearest, as Rust's `as f32` does.
        return np.asarray(out, dtype=np.float64).astype(np.float32)

    def _per_wing(self, v: Sequence[float], what: str) -> Tuple[float, ...]:
        t = tuple(float(x) for x in v)
        if len(t) != self.spec.wings:
            raise ValueError(f"{what} has {len(t)} values, expected {self.spec.wings}")
        return t
