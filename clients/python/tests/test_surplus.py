"""A real bench never waits: the uploader's hand-over against a stalled or slow fake learner, and
the example host's ``--realtime`` slot loop (no Rust binary).

- ``surplus="drop_oldest"`` (the default): :meth:`Uploader.add` returns while the learner is
  stalled and the buffer is full; what is dropped is the oldest batch not sent yet, counted, and
  the counters' identity holds exactly; no batch that was sent is dropped (sequence numbers are
  contiguous: a batch is numbered when first sent) and every acknowledged batch is stored.
- ``surplus="wait"``: the old behaviour, the hand-over blocks until there is room.
- ``bench_host.py --realtime``: paced to 0.5 ms slots on the wall clock, with ``missed_deadlines``,
  ``dropped_transitions`` and ``buffer_fill`` in its status file.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Dict, List

import numpy as np
import pytest

from concerto_bench import (
    ConfigError,
    ObservationSpec,
    Reference,
    Transition,
    UploadConfig,
    Uploader,
    UploadStatus,
    connect,
)

from conftest import EXAMPLE
from fake_learner import OBS, FakeLearner, observation_spec, tiny_onnx

#: Generous bounds: these tests assert that nothing waits for seconds, never sub-ms timings.
NEVER_BLOCKS_S = 10.0


@pytest.fixture
def learner():
    fl = FakeLearner().start()
    yield fl
    fl.stop()


def tr(i: int, version: int = 1) -> Transition:
    """Transition number ``i``: its reward is -i (exact in float32), so the learner's stored
    rewards say which transitions arrived."""
    obs = np.full(OBS, (i % 7) / 10.0, np.float32)
    return Transition(obs, np.full(4, 0.1, np.float32), -float(i), obs, False, version)


def stored_indices(fl: FakeLearner) -> List[int]:
    with fl.lock:
        return sorted(int(-r) for rs in fl.stored_rewards.values() for r in rs)


def identity_holds(s: UploadStatus) -> bool:
    """The identity of the uploader's docstring, exactly."""
    return s.dropped_transitions == (
        s.handed_over_transitions
        - s.acked_own_transitions
        - s.pending_transitions
        - s.rejected_transitions
        - s.unwanted_transitions
    )


def wait_until(pred, timeout: float, what: str) -> None:
    t = time.monotonic()
    while not pred():
        if time.monotonic() - t > timeout:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.01)


def uploader(fl: FakeLearner, **cfg) -> Uploader:
    client = connect(fl.url)
    reg = client.register("e", "py-surplus")
    return Uploader(client, reg, "e", worker_name="py-surplus", config=UploadConfig(**cfg)).start()


def test_surplus_is_validated():
    assert UploadConfig().surplus == "drop_oldest", "a bench never waits by default"
    assert UploadConfig(surplus="wait").surplus == "wait"
    with pytest.raises(ConfigError) as e:
        UploadConfig(surplus="drop_newest")
    assert "surplus must be one of 'drop_oldest', 'wait'" in str(e.value) and "drop_newest" in str(e.value)


def test_add_never_blocks_on_a_stalled_learner_and_drops_the_oldest_unsent(learner):
    # 4 transitions a batch, 8 batches held, 4 of them in flight.
    up = uploader(learner, batch_size=4, buffer_batches=8, max_in_flight=4, ack_deadline=120)
    learner.stall()
    # Batches 0..3 go out (sent: the learner's stream holds them, unanswered).
    for i in range(16):
        assert up.add(tr(i))
    wait_until(lambda: up.status().last_sent_sequence == 4, 10, "the first 4 batches sent")
    # 96 more batches while the learner takes nothing: the loop flies on.
    t = time.monotonic()
    worst = 0.0
    for i in range(16, 400):
        a = time.monotonic()
        assert up.add(tr(i))
        up.record_step(0.01, [0.0] * 4)
        worst = max(worst, time.monotonic() - a)
    took = time.monotonic() - t
    assert took < NEVER_BLOCKS_S and worst < NEVER_BLOCKS_S, (took, worst)
    s = up.status()
    # Held: batches 0..3 (sent) and the 4 newest, 96..99 (unsent); 4..95 dropped, oldest first.
    assert (s.dropped_batches, s.dropped_transitions) == (92, 368), s
    assert (s.pending_batches, s.pending_transitions, s.buffer_fill) == (8, 32, 1.0), s
    assert s.handed_over_transitions == s.sent_transitions == 400
    assert s.last_sent_sequence == 4, "nothing new is sent while 4 are in flight"
    assert identity_holds(s), s
    # The learner comes back: everything held arrives, exactly once.
    learner.resume()
    assert up.close(timeout=30), up.status()
    s = up.status()
    assert stored_indices(learner) == list(range(16)) + list(range(384, 400))
    assert [x[0] for x in learner.stored] == list(range(1, 9)), "contiguous: dropped ones had no number"
    assert (s.acked_own_transitions, s.acked_batches, s.pending_transitions, s.buffer_fill) == (32, 8, 0, 0.0)
    assert s.dropped_transitions == 368 and identity_holds(s), s


def test_new_batch_is_dropped_when_every_held_batch_was_sent(learner):
    # All 4 held batches are in flight: the new ones have nothing older to displace.
    up = uploader(learner, batch_size=2, buffer_batches=4, max_in_flight=4, ack_deadline=120)
    learner.stall()
    for i in range(8):
        assert up.add(tr(i))
    wait_until(lambda: up.status().last_sent_sequence == 4, 10, "4 batches sent")
    for i in range(8, 20):
        assert up.add(tr(i)), "True: the host keeps flying, the drop is counted"
    s = up.status()
    assert (s.dropped_batches, s.dropped_transitions, s.pending_batches) == (6, 12, 4), s
    assert identity_holds(s), s
    learner.resume()
    assert up.close(timeout=30)
    assert stored_indices(learner) == list(range(8)), "the sent ones, never a newer one in their place"
    assert identity_holds(up.status())


def test_sent_batches_survive_reconnects_while_the_surplus_is_dropped(learner):
    # The learner stalls long enough for the uploader to give up on the stream (ack_deadline)
    # and reconnect, more than once, while the loop keeps handing over into a full buffer.
    up = uploader(learner, batch_size=4, buffer_batches=6, max_in_flight=2, ack_deadline=0.3)
    learner.stall()
    produced = 0
    t = time.monotonic()
    while up.status().reconnects < 2 or produced < 200:
        assert up.add(tr(produced))
        produced += 1
        time.sleep(0.001)  # ~1,000 transitions a second, as an interleaved 2 kHz loop
        assert time.monotonic() - t < 60, up.status()
    s = up.status()
    assert s.dropped_batches > 0 and s.buffer_fill == 1.0, s
    assert identity_holds(s), s
    sent_before = s.last_sent_sequence
    learner.resume()
    for i in range(produced, produced + 40):  # the learner back: new ones flow again
        assert up.add(tr(i))
    produced += 40
    assert up.close(timeout=30), up.status()
    s = up.status()
    assert identity_holds(s), s
    assert s.handed_over_transitions == produced and s.pending_transitions == 0
    seqs = [x[0] for x in learner.stored]
    # Every number used was stored (no sent batch was ever dropped), once, in order.
    assert seqs == list(range(1, s.last_sent_sequence + 1)) and s.last_sent_sequence >= sent_before
    assert s.acked_own_transitions == sum(x[1] for x in learner.stored) == len(stored_indices(learner))
    # Acknowledged ⊆ received by the learner; the first batches (sent before the stall) are in.
    assert set(seqs) <= set(learner.received)
    got = stored_indices(learner)
    assert got[:8] == list(range(8)) and len(set(got)) == len(got)
    assert s.dropped_transitions == produced - len(got)
    assert s.reconnects >= 2


def test_wait_still_blocks_until_the_learner_makes_room(learner):
    up = uploader(learner, batch_size=2, buffer_batches=3, max_in_flight=2, ack_deadline=120, surplus="wait")
    learner.stall()
    done = threading.Event()
    handed: List[int] = []

    def loop() -> None:
        for i in range(40):
            up.add(tr(i))
            handed.append(i)
        done.set()

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    # 3 batches held (2 sent, 1 waiting), the 4th cut blocks: 6 handed over, the 8th add waits.
    wait_until(lambda: len(handed) >= 7, 10, "the buffer to fill")
    time.sleep(1.0)
    assert not done.is_set() and len(handed) == 7, "blocked on the full buffer"
    s = up.status()
    assert (s.pending_batches, s.buffer_fill, s.dropped_transitions) == (3, 1.0, 0), s
    learner.resume()
    assert done.wait(NEVER_BLOCKS_S), "room again: the loop goes on"
    assert up.close(timeout=30)
    s = up.status()
    assert stored_indices(learner) == list(range(40)), "nothing dropped"
    assert s.dropped_transitions == 0 and identity_holds(s)


def test_identity_holds_with_rejected_and_unwanted_transitions(learner):
    learner.reject_sequences = {3}
    learner.finish_at_sequence = 6
    up = uploader(learner, batch_size=4, buffer_batches=64)  # room for the reconnect's backlog
    i = 0
    while not up.finished:
        up.add(tr(i))
        i += 1
        assert identity_holds(up.status())
        time.sleep(0.002)
        assert i < 5000, up.status()
    for j in range(i, i + 10):
        assert not up.add(tr(j)), "after the end: refused, counted"
    assert up.close(timeout=10)
    s = up.status()
    assert s.rejected_batches == 1 and s.rejected_transitions == 4, s
    assert s.unwanted_transitions >= 10 and s.dropped_transitions == 0, s
    assert s.handed_over_transitions == i + 10 and identity_holds(s), s
    assert s.acked_own_transitions == 20 and [x[0] for x in learner.stored][:5] == [1, 2, 4, 5, 6]


# -- the example host ------------------------------------------------------------------------


def write_trace(path: Path, rows: int) -> None:
    """A recording of a bench that tracks the reference exactly (no supervisor override, no
    termination), with the policy owning the odd slots."""
    spec = ObservationSpec.from_proto(observation_spec())
    ref = Reference(spec)
    cols = ["step", "t"] + [f"{n}{i}" for n in ("phi", "phi_dot", "torque") for i in range(1, 5)]
    with open(path, "w") as f:
        f.write(",".join(cols + ["reward", "owner"]) + "\n")
        for k in range(rows):
            t = k * spec.dt_s
            vals = [k, t, *ref.angles(t), *ref.rates(t), 0.0, 0.0, 0.0, 0.0]
            owner = "policy" if spec.is_policy_slot(k) else "classical"
            f.write(",".join(repr(float(v)) if i else str(v) for i, v in enumerate(vals)) + f",0.01,{owner}\n")


def run_host(fl: FakeLearner, tmp: Path, *args: str, timeout: float = 120) -> Dict:
    trace = tmp / "t.csv"
    write_trace(trace, 1200)
    status = tmp / "host.json"
    t = time.monotonic()
    r = subprocess.run(
        [sys.executable, str(EXAMPLE), "--learner", fl.url, "--experiment", "e", "--trace", str(trace),
         "--worker-name", "py-rt", "--status-file", str(status), "--ack-timeout", "60", *args],
        capture_output=True, text=True, timeout=timeout,
    )
    wall = time.monotonic() - t
    assert r.returncode == 0, r.stderr[-4000:]
    s = json.loads(status.read_text())
    s["_wall"] = wall
    return s


@pytest.fixture
def policy_learner():
    fl = FakeLearner()
    fl.models[1] = tiny_onnx(0.5)
    fl.start()
    yield fl
    fl.stop()


def test_bench_host_realtime_paces_and_reports(policy_learner, tmp_path):
    pytest.importorskip("onnxruntime")
    s = run_host(policy_learner, tmp_path, "--realtime", "--transitions", "300", "--batch", "16")
    dt = 0.0005
    assert s["pace"] == "realtime" and s["exit"] == "done"
    slots = s["env_steps"]
    assert slots >= 600, "at least two slots a transition (interleaved)"
    # Paced: slot k cannot have started before t0 + k·dt.
    assert s["loop_seconds"] >= (slots - 1) * dt and s["_wall"] >= slots * dt, s
    assert s["loop_seconds"] < slots * dt + 60, "generous: a slow machine misses deadlines, it does not stop"
    for k in ("missed_deadlines", "dropped_transitions", "dropped_batches", "buffer_fill",
              "handed_over_transitions", "pending_transitions", "max_slot_overrun_ms"):
        assert k in s, k
    assert 0 <= s["missed_deadlines"] <= slots
    assert s["acknowledged_transitions"] == 300 and s["pending_transitions"] == 0 and s["buffer_fill"] == 0.0
    assert s["dropped_transitions"] == (
        s["handed_over_transitions"] - s["acknowledged_transitions"] - s["pending_transitions"]
        - s["rejected_transitions"] - s["unwanted_transitions"]
    )
    print(f"\n--realtime: {slots} slots in {s['loop_seconds']:.3f} s (≥ {slots * dt:.3f}), "
          f"{s['missed_deadlines']} deadlines missed, worst overrun {s['max_slot_overrun_ms']:.3f} ms")


def test_bench_host_realtime_drops_instead_of_waiting_for_a_slow_learner(policy_learner, tmp_path):
    pytest.importorskip("onnxruntime")
    policy_learner.ack_delay = 0.02  # ≤ 50 batches of 8 a second: 400 transitions/s, < 1,000/s
    s = run_host(policy_learner, tmp_path, "--realtime", "--transitions", "400", "--batch", "8",
                 "--buffer-batches", "4")
    assert s["exit"] == "done" and s["acknowledged_transitions"] == 400, s
    assert s["dropped_transitions"] > 0 and s["dropped_batches"] > 0, s
    assert s["dropped_transitions"] == s["handed_over_transitions"] - 400 - s["unwanted_transitions"]
    assert s["loop_seconds"] >= (s["env_steps"] - 1) * 0.0005
    with policy_learner.lock:
        seqs = [x[0] for x in policy_learner.stored]
    assert seqs == list(range(1, len(seqs) + 1)) and sum(x[1] for x in policy_learner.stored) == 400


def test_bench_host_learner_pace_waits_and_drops_nothing(policy_learner, tmp_path):
    pytest.importorskip("onnxruntime")
    policy_learner.ack_delay = 0.01
    s = run_host(policy_learner, tmp_path, "--pace", "learner", "--speed", "0", "--transitions", "200",
                 "--batch", "8", "--buffer-batches", "2")
    assert s["pace"] == "learner" and s["exit"] == "done"
    assert s["dropped_transitions"] == 0 and s["missed_deadlines"] == 0 and s["acknowledged_transitions"] == 200
    assert s["handed_over_transitions"] == 200
