"""The example bench host against a real ``concerto learner`` process, beside a Rust worker, with a
``kill -9`` of the learner in the middle. Needs CONCERTO_BIN."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

from conftest import EXAMPLE, create_experiment, free_port

SMALL_TOML = (
    "[sac]\nlearning_starts = 256\nreplay_capacity = 100000\n\n"
    "[learner]\npublish_every_updates = 250\n"
)
N = 20_000


class Procs:
    """The processes this test started, killed by their own handle at the end."""

    def __init__(self) -> None:
        self.all: List[subprocess.Popen] = []

    def start(self, args: List[str], log: Path, env: Optional[Dict[str, str]] = None) -> subprocess.Popen:
        f = open(log, "ab")
        p = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, env=env)
        f.close()
        self.all.append(p)
        return p

    def cleanup(self) -> None:
        for p in self.all:
            if p.poll() is None:
                p.kill()
                p.wait(10)


def wait_for(pred, timeout: float, what: str, poll: float = 0.2):
    t = time.monotonic()
    while time.monotonic() - t < timeout:
        v = pred()
        if v:
            return v
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def read_json(p: Path) -> Optional[dict]:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def test_bench_host_against_live_learner(concerto_bin: Path, policy_trace: Path, tmp_path: Path):
    procs = Procs()
    try:
        _scenario(concerto_bin, policy_trace, tmp_path, procs)
    finally:
        procs.cleanup()


def _scenario(bin_: Path, trace: Path, tmp: Path, procs: Procs) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    token = tmp / "token"
    token.write_text("py-bench-secret\n")
    cfg = tmp / "small.toml"
    cfg.write_text(SMALL_TOML)
    data = tmp / "data"
    learner_args = [
        str(bin_), "learner", "--listen", f"127.0.0.1:{port}", "--data", str(data),
        "--token-file", str(token), "--checkpoint-secs", "3600",
    ]
    learner = procs.start(learner_args, tmp / "learner.log")

    wait_for(lambda: create_experiment(bin_, url, token, "py1", cfg), 60, "the experiment to be created")

    def status() -> Optional[dict]:
        r = subprocess.run(
            [str(bin_), "experiment", "status", "--learner", url, "--token-file", str(token), "--id", "py1"],
            capture_output=True, text=True,
        )
        return json.loads(r.stdout) if r.returncode == 0 else None

    rust = procs.start(
        [str(bin_), "worker", "--learner", url, "--token-file", str(token), "--experiment", "py1",
         "--worker-name", "rust-1", "--batch", "32", "--status-file", str(tmp / "rust-1.json")],
        tmp / "rust-1.log",
        env=dict(os.environ, CONCERTO_LOG="info"),
    )
    host_status = tmp / "py-1.json"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    host = procs.start(
        [sys.executable, str(EXAMPLE), "--learner", url, "--experiment", "py1", "--token-file", str(token),
         "--trace", str(trace), "--transitions", str(N), "--worker-name", "py-1", "--batch", "64",
         "--status-file", str(host_status)],
        tmp / "py-1.log",
        env=env,
    )

    # Part way: some of the host's batches acknowledged, with a policy it runs; then kill -9.
    before = wait_for(
        lambda: (s := read_json(host_status)) is not None
        and s["acknowledged_sequence"] >= 30
        and s["onnx_versions_run"]
        and s,
        180,
        "30 acknowledged host batches",
    )
    assert host.poll() is None, "the host is still running when the learner is killed"
    learner.send_signal(signal.SIGKILL)
    learner.wait(10)
    time.sleep(1.0)
    learner = procs.start(learner_args, tmp / "learner.log")

    assert host.wait(600) == 0, (tmp / "py-1.log").read_text()[-4000:]
    s = read_json(host_status)
    assert s is not None
    final = wait_for(status, 30, "the experiment status after the restart")
    workers = {w["worker_name"]: w for w in final["workers"]}
    print(
        f"\nhost before kill: {before['acknowledged_sequence']} batches; after: {s['acknowledged_sequence']} "
        f"batches, {s['acknowledged_transitions']} transitions, {s['reconnects']} reconnects, "
        f"{s['duplicate_acks']} duplicate acks; ONNX versions run {len(s['onnx_versions_run'])} "
        f"({s['onnx_versions_run'][:3]}..{s['onnx_versions_run'][-1]}); "
        f"learner: py-1 {workers.get('py-1', {}).get('accepted_transitions')}, "
        f"rust-1 {workers.get('rust-1', {}).get('accepted_transitions')}, obs Δ vs trace "
        f"{s['obs_max_abs_diff_vs_trace']}"
    )
    assert s["exit"] == "done"
    assert s["acknowledged_transitions"] == N
    assert s["sent_transitions"] == N
    assert s["learner_accepted_transitions"] == N
    assert s["rejected_batches"] == 0 and s["pending_batches"] == 0
    assert s["reconnects"] >= 1, "the host reconnected after the kill"
    assert "py-1" in workers and "rust-1" in workers, workers
    assert workers["py-1"]["accepted_transitions"] == N, "every host transition stored exactly once"
    assert workers["py-1"]["worker_id"] == s["worker_id"]
    assert workers["rust-1"]["accepted_transitions"] > 0
    assert workers["rust-1"]["worker_id"] != workers["py-1"]["worker_id"]
    assert len(set(s["onnx_versions_run"])) >= 2, s["onnx_versions_run"]
    assert set(s["onnx_versions_run"]) <= set(s["policy_versions_seen"])
    assert s["obs_max_abs_diff_vs_trace"] is not None and s["obs_max_abs_diff_vs_trace"] <= 1e-6
    assert s["supervisor_disagreements"] == 0

    rust.send_signal(signal.SIGTERM)
    try:
        rust.wait(30)
    except subprocess.TimeoutExpired:
        raise AssertionError(
            "the Rust worker did not exit within 30 s of SIGTERM; its log ends:\n"
            + (tmp / "rust-1.log").read_text()[-4000:]
        ) from None
    learner.send_signal(signal.SIGTERM)
    learner.wait(60)
