"""A host built on ``RegisterResponse`` alone (docs/bench-host.md): no gain, period, clamp,
filter or threshold of its own. It registers with a real learner, downloads version 1 as ONNX,
and replays a ``concerto simulate --policy --trace`` of that experiment slot by slot: every
classical and supervisor torque is the recorded one bit for bit, every policy torque the ONNX
action times ``torque_scale`` (float32 inference on two runtimes: 1e-5 of the scale). Needs
CONCERTO_BIN."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from concerto_bench import (
    ClassicalController,
    ObservationBuilder,
    OnnxPolicy,
    Reference,
    SafetySupervisor,
    Trace,
    connect,
)

from conftest import create_experiment, free_port, run
from test_live_learner import Procs, wait_for

# A clamp the partner reaches, a filtered D term and a 20° supervisor the untrained policy trips:
# every number the host needs differs from its default.
PARTNER_TOML = (
    "[rollout]\nclassical_clamp = 0.2\nclassical_derivative_filter = 3\nsupervisor_deg = 20.0\n"
)
STEPS = 3000


def test_a_host_from_the_register_response_replays_the_worker(concerto_bin: Path, tmp_path: Path):
    procs = Procs()
    try:
        _scenario(concerto_bin, tmp_path, procs)
    finally:
        procs.cleanup()


def _scenario(bin_: Path, tmp: Path, procs: Procs) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    token = tmp / "token"
    token.write_text("host-contract-secret\n")
    cfg = tmp / "partner.toml"
    cfg.write_text(PARTNER_TOML)
    data = tmp / "data"
    learner = procs.start(
        [str(bin_), "learner", "--listen", f"127.0.0.1:{port}", "--data", str(data),
         "--token-file", str(token)],
        tmp / "learner.log",
    )

    wait_for(lambda: create_experiment(bin_, url, token, "hc", cfg), 60, "the learner to take the experiment")
    client = connect(url, token_file=token)
    reg = client.register("hc", worker_name="py-contract")
    spec = reg.observation
    assert reg.latest_version == 1, "version 1 exists from the experiment's creation"
    assert spec.classical_clamp_nm == 0.2 and spec.classical_derivative_filter == 3
    download = client.get_policy_onnx("hc", 1)
    assert download.version == 1
    client.close()
    learner.kill()
    learner.wait(10)

    trace_csv = tmp / "t.csv"
    run(
        bin_, "simulate", "--condition", "40hz-standard", "--policy", str(data / "experiments" / "hc"),
        "--version", "1", "--steps", str(STEPS), "--trace", str(trace_csv),
    )
    trace = Trace.load(trace_csv)
    assert trace.obs is not None

    pid = ClassicalController.from_spec(spec)
    sup = SafetySupervisor.from_spec(spec)
    assert pid is not None and sup is not None
    policy = OnnxPolicy(download.model, 1, obs_dim=spec.obs_dim)
    ref = Reference(spec)
    builder = ObservationBuilder(spec)
    builder.reset(trace.phi[0])
    owners = {"classical": 0, "supervisor": 0, "policy": 0}
    clamped = 0
    worst_policy = 0.0
    for k in range(len(trace) - 1):
        step = int(trace.step[k])
        phi, recorded = trace.phi[k], trace.torque[k]
        owner = trace.owner[k]
        if spec.is_policy_slot(step):
            brake = sup.check(ref, step, phi, trace.phi_dot[k])
            if brake is not None:
                assert owner == "supervisor", f"row {k}: the host's supervisor takes the slot"
                assert brake.tolist() == recorded.tolist(), f"row {k}: brake {brake} vs {recorded}"
            else:
                assert owner == "policy", f"row {k}: the host lets the policy act, Rust did not"
                obs = builder.build(step)
                torque = policy.act(obs).astype(np.float64) * spec.torque_scale
                worst_policy = max(worst_policy, float(np.max(np.abs(torque - recorded))))
        else:
            assert owner == "classical", f"row {k}: slot {step} is the partner's"
            u = pid.update(ref.errors(step, phi))
            assert u == recorded.tolist(), f"row {k}: partner {u} vs recorded {recorded.tolist()}"
            clamped += any(abs(v) == spec.classical_clamp_nm for v in u)
        owners[owner] += 1
        builder.record(recorded, trace.phi[k + 1])
    print(f"replayed {len(trace) - 1} slots {owners}, {clamped} clamped, policy max |Δ| {worst_policy:.3g} N·m")
    assert min(owners.values()) > 0, f"every owner flew some slots: {owners}"
    assert clamped > 0, "the clamp from the spec was reached"
    assert worst_policy <= 1e-5 * spec.torque_scale, f"policy torques: max |Δ| {worst_policy}"
