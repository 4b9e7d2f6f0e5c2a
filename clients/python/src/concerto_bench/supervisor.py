"""The safety supervisor of docs/safety.md, so that a bench run by this host gets the same
protection as a Rust worker's (``SafetySupervisor`` in ``crates/concerto-control/src/closed_loop.rs``).

On a policy slot, with E_i = φ_ref,i − φ_i and Ė_i = φ̇_ref,i − φ̇_i (the reference's analytic
rate, the bench's measured rate): if any |E_i| or |E_i + Ė_i·horizon| exceeds the threshold, the
supervisor's PD brake u_i = kp·E_i + kd·Ė_i replaces the policy's torque, and the slot records no
transition (the policy did not act). A check on E alone reacts too late at 60 Hz, and repeating
the classical command fails with an undamped PI partner — hence prediction plus brake.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence

import numpy as np

from .observation import DEG, ObservationSpec, Reference


@dataclass(frozen=True)
class SafetySupervisor:
    """The rule with its four numbers (threshold in rad, look-ahead in s, brake gains)."""

    threshold_rad: float
    horizon_s: float
    kp: float
    kd: float

    @classmethod
    def from_spec(cls, spec: ObservationSpec) -> Optional["SafetySupervisor"]:
        """The experiment's supervisor, or ``None`` when it has none: ``supervisor_deg`` unset,
        or no classical partner (pure SAC runs unsupervised, as in Rust)."""
        if spec.supervisor_deg is None or spec.controller == "none":
            return None
        return cls(
            # The learner's own conversion when it sends one (a learner before `supervisor_rad`
            # does not): the same float the Rust supervisor compares against.
            threshold_rad=(
                spec.supervisor_rad
                if spec.supervisor_rad is not None
                else spec.supervisor_deg * DEG
            ),
            horizon_s=spec.supervisor_horizon_s,
            kp=spec.supervisor_kp,
            kd=spec.supervisor_kd,
        )

    def must_override(self, e: Sequence[float], e_dot: Sequence[float]) -> bool:
        """Whether the policy must yield the slot for errors ``e`` and error rates ``e_dot``."""
        th, h = self.threshold_rad, self.horizon_s
        return any(abs(v) > th or abs(v + d * h) > th for v, d in zip(e, e_dot))

    def brake(self, e: Sequence[float], e_dot: Sequence[float]) -> List[float]:
        """The brake torque kp·E + kd·Ė per wing, N·m."""
        return [self.kp * v + self.kd * d for v, d in zip(e, e_dot)]

    def check(
        self,
        reference: Reference,
        step: int,
        phi: Sequence[float],
        phi_dot: Sequence[float],
    ) -> Optional[np.ndarray]:
        """At the start of policy slot ``step`` with the measured angles and rates: the brake
        torque to apply instead of the policy's (float64 [4]), or ``None`` to let the policy act."""
        t = reference.time(step)
        r = reference.angles(t)
        rate = reference.rates(t)
        e = [r[i] - float(phi[i]) for i in range(len(r))]
        e_dot = [rate[i] - float(phi_dot[i]) for i in range(len(r))]
        if not self.must_override(e, e_dot):
            return None
        return np.asarray(self.brake(e, e_dot), dtype=np.float64)
