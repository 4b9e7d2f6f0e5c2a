"""Shared fixtures. Tests against the Rust implementation need ``CONCERTO_BIN`` (the path of a
release ``concerto`` binary); without it they are skipped with a loud reason, and the unit tests
still run."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Dict, List

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # fake_learner, helpers

from concerto_bench import DEG, ObservationSpec  # noqa: E402

CLIENT_DIR = Path(__file__).resolve().parent.parent
EXAMPLE = CLIENT_DIR / "examples" / "bench_host.py"

#: Table 1 (crates/concerto-plant/src/condition.rs): frequency, amplitudes in degrees.
TABLE1 = {
    "20hz-standard": (20.0, [60.0] * 4),
    "40hz-standard": (40.0, [60.0] * 4),
    "40hz-maneuvering": (40.0, [40.0, 80.0, 40.0, 80.0]),
    "60hz-standard": (60.0, [60.0] * 4),
}


def pytest_report_header(config):
    b = os.environ.get("CONCERTO_BIN")
    if not b:
        return "concerto_bench: CONCERTO_BIN is NOT SET - the tests against the Rust binary are SKIPPED"
    return f"concerto_bench: CONCERTO_BIN={b}"


@pytest.fixture(scope="session")
def concerto_bin() -> Path:
    b = os.environ.get("CONCERTO_BIN")
    if not b:
        pytest.skip(
            "CONCERTO_BIN is not set: SKIPPING the tests against the Rust implementation "
            "(set CONCERTO_BIN=/path/to/target/release/concerto)"
        )
    p = Path(b)
    if not (p.is_file() and os.access(p, os.X_OK)):
        pytest.fail(f"CONCERTO_BIN={b} is not an executable file")
    return p


def run(bin_: Path, *args: str, timeout: float = 600) -> str:
    """Run the CLI to completion; its stdout. A failure shows the command and its stderr."""
    r = subprocess.run([str(bin_), *args], capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0:
        raise AssertionError(f"concerto {' '.join(args)} exited {r.returncode}:\n{r.stderr}\n{r.stdout}")
    return r.stdout


def latest_version(bin_: Path, run_dir: Path) -> int:
    log = json.loads(run(bin_, "policy", "log", str(run_dir), "--json"))
    return max(int(v["version"]) for v in log)


def observation_spec_for(run_dir: Path, condition: str = "40hz-standard") -> ObservationSpec:
    """The spec a learner would send for a run directory (its config.json's rollout settings
    and the Table 1 condition), for tests that have no learner to register with."""
    cfg = json.loads((run_dir / "config.json").read_text())
    ro = cfg["rollout"]
    f, amps = TABLE1[condition]
    return ObservationSpec(
        n_ref=int(ro["n_ref"]),
        m_hist=int(ro["m_hist"]),
        wings=4,
        frequency_hz=f,
        amplitudes_rad=tuple(a * DEG for a in amps),
        phases_rad=(0.0, 0.0, math.pi, math.pi),
        dt_s=0.0005,
        torque_scale=float(ro["torque_scale"]),
        controller=str(ro["controller"]),
        supervisor_deg=ro.get("supervisor_deg"),
        supervisor_horizon_s=float(ro["supervisor_horizon_ms"]) * 1e-3,
        supervisor_kp=0.48,
        supervisor_kd=7e-4,
        angle_filter_slots=ro.get("angle_filter_slots"),
        classical_derivative_filter=ro.get("classical_derivative_filter"),
    )


@pytest.fixture(scope="session")
def trained(concerto_bin: Path, tmp_path_factory) -> Dict[str, Path]:
    """``concerto train`` runs, one per actor kind (20,000 steps each), shared by the tests."""
    base = tmp_path_factory.mktemp("runs")
    out: Dict[str, Path] = {}
    for kind in ("concerto", "mlp"):
        d = base / f"run-{kind}"
        run(
            concerto_bin, "train", "--condition", "40hz-standard", "--steps", "20000",
            "--seed", "0", "--actor", kind, "--out", str(d),
        )
        out[kind] = d
    return out


@pytest.fixture(scope="session")
def policy_trace(concerto_bin: Path, trained: Dict[str, Path], tmp_path_factory) -> Path:
    """A recorded bench run flown by the trained concerto-actor policy (torques vary)."""
    p = tmp_path_factory.mktemp("trace") / "t.csv"
    run(
        concerto_bin, "simulate", "--condition", "40hz-standard", "--steps", "4000",
        "--trace", str(p), "--policy", str(trained["concerto"]),
    )
    return p


def create_experiment(bin_: Path, url: str, token: Path, exp_id: str, config: Path) -> bool:
    """``concerto experiment create`` of a 40 Hz standard experiment, seed 0; whether it was
    created (False while the learner is not up yet)."""
    r = subprocess.run(
        [str(bin_), "experiment", "create", "--learner", url, "--token-file", str(token),
         "--condition", "40hz-standard", "--seed", "0", "--id", exp_id, "--config", str(config)],
        capture_output=True, text=True,
    )
    return r.returncode == 0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_obs_csv(path: Path, rows: List[List[float]]) -> None:
    """Observations as CSV with a header; '%.9g' round-trips every float32 exactly."""
    dim = len(rows[0])
    with open(path, "w") as f:
        f.write(",".join(f"obs{i}" for i in range(dim)) + "\n")
        for r in rows:
            f.write(",".join("%.9g" % float(x) for x in r) + "\n")
