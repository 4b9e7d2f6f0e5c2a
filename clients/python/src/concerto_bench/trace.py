"""Reading a ``concerto simulate --trace`` CSV: a recorded bench run, one row per 0.5 ms step.

Why a recorded run: a host can be exercised (and checked value for value against the Rust
``ObservationBuilder``) on real bench states without a bench. Row k holds the state at t_k
(``phi1..4``, ``phi_dot1..4``, ``theta..``), the torque applied over [t_k, t_k+1), the cost r at
t_k (``reward``), who owned slot k (``owner``: classical, policy, empty or supervisor), what the
bench measured at t_k (``meas_phi1..4``, ``meas_phi_dot1..4``: the true state but for a
``[realism]`` bench's noise) and, when the trace has them, the observation built at the start of
step k (``obs0..obs{D-1}``). ``phi``/``phi_dot`` below are the measured values when present.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Union

import numpy as np


@dataclass
class Trace:
    """The columns of a trace as arrays (K rows)."""

    step: np.ndarray  # int64 [K]
    t: np.ndarray  # float64 [K]
    phi: np.ndarray  # float64 [K, 4]
    phi_dot: np.ndarray  # float64 [K, 4]
    torque: np.ndarray  # float64 [K, 4]
    reward: np.ndarray  # float64 [K]
    owner: List[str]  # [K]; "" when the trace has no owner column
    obs: Optional[np.ndarray]  # float32 [K, D], or None without obs columns

    def __len__(self) -> int:
        return len(self.step)

    @property
    def obs_dim(self) -> Optional[int]:
        return None if self.obs is None else int(self.obs.shape[1])

    @classmethod
    def load(cls, path: Union[str, Path]) -> "Trace":
        """Parse a trace; a missing column is a ``ValueError`` naming it. Values are parsed with
        ``float()``, which reads Rust's shortest round-trip decimals back to the same float64."""
        with open(path, newline="") as f:
            rows = csv.reader(f)
            try:
                header = next(rows)
            except StopIteration:
                raise ValueError(f"{path}: empty trace") from None
            body = [r for r in rows if r]
        col = {name: i for i, name in enumerate(header)}

        def need(name: str) -> int:
            if name not in col:
                raise ValueError(f"{path}: no `{name}` column (has {header[:8]}...)")
            return col[name]

        def floats(names: List[str], blank_ok: bool = False) -> np.ndarray:
            idx = [need(n) for n in names]
            if blank_ok:  # obs columns may be left blank on rows that built none
                return np.array(
                    [[float(r[i]) if r[i] else np.nan for i in idx] for r in body], dtype=np.float64
                )
            return np.array([[float(r[i]) for i in idx] for r in body], dtype=np.float64)

        wings = [1, 2, 3, 4]
        obs_names = []
        while f"obs{len(obs_names)}" in col:
            obs_names.append(f"obs{len(obs_names)}")
        owner_i = col.get("owner")
        meas = "meas_" if "meas_phi1" in col else ""
        return cls(
            step=np.array([int(r[need("step")]) for r in body], dtype=np.int64),
            t=floats(["t"])[:, 0] if body else np.zeros(0),
            # What the bench measured (noise, delay) when the trace has it; the true state otherwise
            # (the same on an ideal bench). The observation and the supervisor see measurements.
            phi=floats([f"{meas}phi{i}" for i in wings]),
            phi_dot=floats([f"{meas}phi_dot{i}" for i in wings]),
            torque=floats([f"torque{i}" for i in wings]),
            reward=floats(["reward"])[:, 0] if body else np.zeros(0),
            owner=[r[owner_i] for r in body] if owner_i is not None else [""] * len(body),
            obs=floats(obs_names, blank_ok=True).astype(np.float32) if obs_names else None,
        )
