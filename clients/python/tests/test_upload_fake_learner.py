"""The uploader and the policy watcher against an in-process fake learner (no Rust binary):
numbering from last_sequence + 1, one version per batch, resend after a broken stream with
nothing stored twice, the bearer token on every call, permanent refusals raised at once,
``finished`` respected, ONNX download → slot."""

from __future__ import annotations

import time

import grpc
import numpy as np
import pytest

from concerto_bench import (
    OnnxPolicy,
    PermanentRpcError,
    PolicySlot,
    PolicyWatcher,
    Transition,
    UploadConfig,
    Uploader,
    connect,
)

from fake_learner import FakeLearner, tiny_onnx

OBS = 36


@pytest.fixture
def learner():
    fl = FakeLearner(token="s3cret").start()
    yield fl
    fl.stop()


def tr(version: int, i: int) -> Transition:
    obs = np.full(OBS, i % 7 / 10.0, np.float32)
    return Transition(obs, np.full(4, 0.1, np.float32), -0.01 * i, obs, False, version)


def test_numbering_versions_resend_and_no_duplicate_storage(learner):
    learner.last_sequence = 41  # this worker id already had 41 batches acknowledged
    learner.accepted = 100
    # Break the stream twice after storing a batch but before its acknowledgement.
    learner.break_after_store = {45, 50}
    client = connect(learner.url, token="s3cret")
    reg = client.register_with_retry("e", "py-unit")
    assert (reg.worker_id, reg.last_sequence, reg.lease) == (7, 41, 1234)
    assert reg.observation.obs_dim == OBS
    up = Uploader(client, reg, "e", worker_name="py-unit", config=UploadConfig(batch_size=8)).start()
    n, version = 300, 1
    for i in range(n):
        if i in (50, 51, 120):  # version changes cut batches early
            version += 1
        assert up.add(tr(version, i))
        up.record_step(0.01, [0.0] * 4, False)
    assert up.close(timeout=60), up.status()
    s = up.status()
    seqs = [x[0] for x in learner.stored]
    assert seqs[0] == 42, "numbered from last_sequence + 1"
    assert seqs == sorted(set(seqs)) == list(range(42, 42 + len(seqs))), "each stored once, in order"
    assert sum(x[1] for x in learner.stored) == n, "every transition stored exactly once"
    assert learner.accepted == 100 + n
    assert s.acked_own_transitions == n and s.acked_transitions == 100 + n
    assert s.sent_transitions == n and s.pending_batches == 0
    assert s.reconnects >= 2, "two broken streams"
    # Batches 45 and 50 were stored but not acknowledged: the re-registration's last_sequence
    # told the uploader so, and it resent only what was above (nothing arrived twice).
    assert learner.duplicates == 0 and s.duplicate_acks == 0
    # Leases: the reconnects re-registered with the lease held.
    assert all(r.lease == 1234 for r in learner.registrations[1:])
    assert all(r.worker_name == "py-unit" for r in learner.registrations)
    # Batches: sizes ≤ 8, a version change cuts early.
    versions = [x[2] for x in learner.stored]
    assert versions == sorted(versions)
    assert all(1 <= c <= 8 for _, c, _ in learner.stored)


def test_permanent_refusals_raise_at_once(learner):
    t = time.monotonic()
    with pytest.raises(PermanentRpcError) as e:
        connect(learner.url, token="wrong").register_with_retry("e", "py-unit")
    assert e.value.code == grpc.StatusCode.UNAUTHENTICATED and "wrong bearer token" in str(e.value)
    learner.register_code = grpc.StatusCode.ALREADY_EXISTS
    with pytest.raises(PermanentRpcError) as e:
        connect(learner.url, token="s3cret").register_with_retry("e", "py-unit")
    assert e.value.code == grpc.StatusCode.ALREADY_EXISTS
    assert time.monotonic() - t < 5, "no retrying"


def test_unreachable_learner_is_retried_then_gives_up():
    from concerto_bench import RetryableRpcError

    slept = []
    c = connect("http://127.0.0.1:1")
    with pytest.raises(RetryableRpcError) as e:
        c.register_with_retry("e", "x", max_attempts=3, sleep=slept.append)
    assert e.value.code == grpc.StatusCode.UNAVAILABLE
    assert len(slept) == 2 and all(0.04 <= d <= 0.31 for d in slept), slept


def test_finished_stops_the_upload(learner):
    learner.finish_at_sequence = 3
    client = connect(learner.url, token="s3cret")
    reg = client.register("e", "py-unit")
    up = Uploader(client, reg, "e", worker_name="py-unit", config=UploadConfig(batch_size=4)).start()
    for i in range(40):
        up.add(tr(1, i))
        if up.finished:
            break
        time.sleep(0.01)
    deadline = time.monotonic() + 10
    while not up.finished and time.monotonic() < deadline:
        time.sleep(0.05)
    assert up.finished
    assert up.close(timeout=10)
    s = up.status()
    assert s.experiment_finished and learner.last_sequence == 3
    assert s.sent_transitions == s.acked_own_transitions + s.unwanted_transitions, s
    assert not up.add(tr(1, 0)), "after the end, transitions are refused and counted"


def test_policy_watcher_polls_downloads_and_swaps(learner):
    learner.models[1] = tiny_onnx(1.0)
    client = connect(learner.url, token="s3cret")
    slot = PolicySlot()
    w = PolicyWatcher(client.config, "e", slot, OBS, poll_period=0.1).start()
    try:
        assert slot.wait(10), "first policy arrives"
        p, v = slot.current()
        assert v == 1 and isinstance(p, OnnxPolicy)
        obs = np.linspace(-0.5, 0.5, OBS).astype(np.float32)
        assert np.allclose(p.act(obs), np.tanh(obs[:4]), atol=1e-6)
        learner.models[2] = tiny_onnx(2.0)
        w.wake()
        deadline = time.monotonic() + 10
        while slot.version < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        p2, v2 = slot.current()
        assert v2 == 2 and np.allclose(p2.act(obs), np.tanh(2 * obs[:4]), atol=1e-6)
        assert w.polling, "WatchPolicy UNIMPLEMENTED → LatestVersion polling"
        assert w.versions_downloaded == [1, 2]
        # Stochastic: tanh(mean + e^-1·ε), seeded generator → reproducible, inside (-1, 1).
        a1 = p2.act(obs, stochastic=True, rng=np.random.default_rng(3))
        a2 = p2.act(obs, stochastic=True, rng=np.random.default_rng(3))
        eps = np.random.default_rng(3).standard_normal((1, 4)).astype(np.float32)[0]
        assert np.array_equal(a1, a2) and a1.dtype == np.float32
        assert np.allclose(a1, np.tanh(2 * obs[:4] + np.exp(np.float32(-1.0)) * eps), atol=1e-6)
    finally:
        w.stop()
