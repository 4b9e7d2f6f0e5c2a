"""The Python side against the Rust one, value for value: the exported ONNX actor against
``concerto policy act``, and the ObservationBuilder against the observations a Rust run recorded.
Needs CONCERTO_BIN."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Dict

import numpy as np
import pytest

from concerto_bench import ObservationBuilder, OnnxPolicy, Reference, SafetySupervisor, Trace

from conftest import latest_version, observation_spec_for, run, write_obs_csv


@pytest.mark.parametrize("kind", ["concerto", "mlp"])
def test_onnx_matches_rust(kind: str, concerto_bin: Path, trained: Dict[str, Path], policy_trace: Path, tmp_path: Path):
    onnx = pytest.importorskip("onnx", reason="the `onnx` package (test extra) checks the model")
    d = trained[kind]
    version = latest_version(concerto_bin, d)
    assert version >= 2, f"the {kind} run published only {version} version(s)"
    model = tmp_path / "model.onnx"
    run(concerto_bin, "policy", "export", str(d), str(version), str(model))
    onnx.checker.check_model(str(model), full_check=True)

    trace = Trace.load(policy_trace)
    assert trace.obs is not None, "the trace has obs columns"
    policy_rows = [k for k, o in enumerate(trace.owner) if o == "policy"]
    recorded = trace.obs[policy_rows[:1000]]
    assert recorded.shape == (1000, 36)
    rng = np.random.default_rng(0)
    random_obs = rng.uniform(-1.5, 1.5, size=(1000, 36)).astype(np.float32)
    obs = np.concatenate([random_obs, recorded]).astype(np.float32)
    obs_csv = tmp_path / "obs.csv"
    write_obs_csv(obs_csv, obs.tolist())
    acts_csv = tmp_path / "acts.csv"
    run(concerto_bin, "policy", "act", str(d), str(version), "--obs", str(obs_csv), "--out", str(acts_csv))
    lines = acts_csv.read_text().splitlines()
    assert lines[0].strip() == "a0,a1,a2,a3"
    rust = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]], dtype=np.float64)
    assert rust.shape == (2000, 4)

    p = OnnxPolicy(model.read_bytes(), version, obs_dim=36)
    out = p.run(obs)
    ours = out["action"].astype(np.float64)
    diff = np.abs(ours - rust)
    print(f"{kind} v{version}: max |Δ| random {diff[:1000].max():.3g}, recorded {diff[1000:].max():.3g}")
    assert diff[:1000].max() <= 1e-5, f"random observations: max |Δ| = {diff[:1000].max()}"
    assert diff[1000:].max() <= 1e-5, f"recorded observations: max |Δ| = {diff[1000:].max()}"
    # The outputs agree with each other: action = tanh(mean), log_std finite; the wrapper's
    # deterministic act is the `action` output.
    assert np.allclose(out["action"], np.tanh(out["mean"]), atol=1e-6)
    assert np.isfinite(out["log_std"]).all()
    assert np.array_equal(p.act(obs[1500]), out["action"][1500])
    # Random inputs exercise the actor beyond the trained region: not all saturated, not constant.
    assert np.std(rust[:1000]) > 1e-3


def test_observation_builder_matches_rust(trained: Dict[str, Path], policy_trace: Path):
    spec = observation_spec_for(trained["concerto"])
    trace = Trace.load(policy_trace)
    assert trace.obs is not None and trace.obs.shape[1] == spec.obs_dim == 36
    policy_rows = [k for k, o in enumerate(trace.owner) if o in ("policy", "supervisor")]
    assert len(policy_rows) >= 1000
    assert np.std(trace.torque[policy_rows, 0]) > 1e-3, "the policy's torques vary"
    b = ObservationBuilder(spec)
    b.reset(trace.phi[0])
    worst, worst_at = 0.0, -1
    compared = 0
    for k in range(len(trace)):
        ref = trace.obs[k]
        if not np.isnan(ref).any():
            o = b.build(int(trace.step[k]))
            d = float(np.max(np.abs(o.astype(np.float64) - ref.astype(np.float64))))
            compared += 1
            if d > worst:
                worst, worst_at = d, k
        if k + 1 < len(trace):
            b.record(trace.torque[k], trace.phi[k + 1])
    print(f"compared {compared} observations, max |Δ| = {worst:.3g} (row {worst_at})")
    assert compared >= len(trace) - 1
    assert worst <= 1e-6, f"max |Δ| = {worst} at row {worst_at}"

    # The supervisor twin decides as the Rust one did on every policy slot of the recording.
    sup = SafetySupervisor.from_spec(spec)
    assert sup is not None
    r = Reference(spec)
    disagree = [
        k for k in policy_rows
        if (sup.check(r, int(trace.step[k]), trace.phi[k], trace.phi_dot[k]) is not None)
        != (trace.owner[k] == "supervisor")
    ]
    assert not disagree, f"supervisor decisions differ on rows {disagree[:10]}"


def test_filtered_observation_builder_matches_rust(concerto_bin: Path, tmp_path: Path):
    """The angle filter (docs/bench-host.md §3) on a noisy bench, where it changes every angle of
    the history: the Python builder fed the recorded measurements and errors gives the Rust
    observations."""
    cfg = tmp_path / "filter.toml"
    cfg.write_text("[rollout]\nangle_filter_slots = 4\n")
    d = tmp_path / "run"
    run(
        concerto_bin, "train", "--condition", "40hz-standard", "--steps", "8000", "--seed", "0",
        "--config", str(cfg), "--out", str(d),
    )
    noisy = tmp_path / "noisy.toml"
    noisy.write_text("[realism]\nangle_noise_deg = 0.2\nseed = 3\n")
    t = tmp_path / "t.csv"
    run(
        concerto_bin, "simulate", "--condition", "40hz-standard", "--steps", "2000",
        "--trace", str(t), "--policy", str(d), "--params", str(noisy),
    )
    spec = observation_spec_for(d)
    assert spec.angle_filter_slots == 4
    trace = Trace.load(t)
    assert trace.obs is not None
    r = Reference(spec)
    # The history starts at rest (zero angles), not at the first noisy measurement.
    b = ObservationBuilder(spec)
    raw = ObservationBuilder(replace(spec, angle_filter_slots=None))
    worst, apart, compared = 0.0, 0.0, 0
    for k in range(len(trace)):
        ref = trace.obs[k]
        if not np.isnan(ref).any():
            o = b.build(int(trace.step[k])).astype(np.float64)
            worst = max(worst, float(np.max(np.abs(o - ref))))
            apart = max(apart, float(np.max(np.abs(raw.build(int(trace.step[k])) - ref))))
            compared += 1
        if k + 1 < len(trace):
            phi = trace.phi[k + 1]
            b.record(trace.torque[k], phi, r.errors(int(trace.step[k]) + 1, phi))
            raw.record(trace.torque[k], phi)
    print(f"compared {compared} filtered observations, max |Δ| = {worst:.3g}; raw apart {apart:.3g}")
    assert compared >= len(trace) - 1
    assert worst <= 1e-6, f"max |Δ| = {worst}"
    assert apart > 1e-3, "the filter changed the observations"
    with pytest.raises(ValueError, match="error_after"):
        b.record(trace.torque[0], trace.phi[0])
