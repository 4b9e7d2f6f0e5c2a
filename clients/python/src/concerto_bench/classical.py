"""The classical partner of the interleaved controller (docs/bench-host.md §2), built from the
:class:`ObservationSpec` alone: a host needs no constants of its own.

It is the twin of ``Pid`` in ``crates/concerto-control/src/pid.rs``, operation for operation in
float64, so that a host reproduces the Rust worker's classical torques bit for bit:

    I_i ← I_i + E_i·T                   (T = ``classical_period_s``: it updates every second slot)
    D_i = (E_i − E_prev,i) / T          (0 on its first update: E_prev = E)
    D_i ← d_i ← d_i + (D_i − d_i)/N     (only with ``classical_derivative_filter`` = N)
    u_i = clamp(kp·E_i + ki·I_i + kd·D_i, ±``classical_clamp_nm``)
"""

from __future__ import annotations

from typing import List, Optional, Sequence

from .errors import ProtocolError
from .observation import ObservationSpec


class ClassicalController:
    """One PID/PI/PD per wing with the spec's gains, period, clamp and derivative filter."""

    def __init__(
        self,
        kp: float,
        ki: float,
        kd: float,
        period_s: float,
        clamp_nm: Optional[float] = None,
        derivative_filter: Optional[int] = None,
        wings: int = 4,
    ) -> None:
        if not period_s > 0.0:
            raise ProtocolError(f"classical_period_s {period_s} must be positive")
        if clamp_nm is not None and not clamp_nm > 0.0:
            raise ProtocolError(f"classical_clamp_nm {clamp_nm} must be positive")
        if derivative_filter is not None and derivative_filter < 1:
            raise ProtocolError(f"classical_derivative_filter {derivative_filter} must be >= 1")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.period_s = float(period_s)
        self.clamp_nm = clamp_nm
        self.derivative_filter = derivative_filter
        self.wings = wings
        self.reset()

    @classmethod
    def from_spec(cls, spec: ObservationSpec) -> Optional["ClassicalController"]:
        """The experiment's partner, or ``None`` for ``controller = none`` (pure SAC)."""
        if spec.controller == "none":
            return None
        return cls(
            spec.classical_kp,
            spec.classical_ki,
            spec.classical_kd,
            spec.classical_period_s,
            spec.classical_clamp_nm,
            spec.classical_derivative_filter,
            spec.wings,
        )

    def reset(self) -> None:
        """A new episode: no integral, no previous error, no filtered derivative."""
        self.integral: List[float] = [0.0] * self.wings
        self.e_prev: Optional[List[float]] = None
        self.d_filtered: List[float] = [0.0] * self.wings

    def update(self, e: Sequence[float]) -> List[float]:
        """The torque (N·m per wing) for tracking errors ``e`` (rad) at a classical slot."""
        e = [float(v) for v in e]
        prev = self.e_prev if self.e_prev is not None else e
        u = [0.0] * self.wings
        for i in range(self.wings):
            self.integral[i] += e[i] * self.period_s
            de = (e[i] - prev[i]) / self.period_s
            if self.derivative_filter is not None:
                self.d_filtered[i] += (de - self.d_filtered[i]) / float(self.derivative_filter)
                de = self.d_filtered[i]
            v = self.kp * e[i] + self.ki * self.integral[i] + self.kd * de
            if self.clamp_nm is not None:
                v = min(max(v, -self.clamp_nm), self.clamp_nm)
            u[i] = v
        self.e_prev = e
        return u
