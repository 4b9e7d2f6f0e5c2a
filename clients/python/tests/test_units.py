"""Unit tests that need no Rust binary: batching by version, sequence numbering, the supervisor
rule, the observation layout, run metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from concerto_bench import (
    DEG,
    Batcher,
    ConfigError,
    ObservationBuilder,
    ObservationSpec,
    Reference,
    RunMetrics,
    SafetySupervisor,
    SequenceExhausted,
    Sequencer,
    Transition,
)
from concerto_bench.sequence import U64_MAX


def spec(n: int = 3, m: int = 3, controller: str = "pid", supervisor_deg=60.0) -> ObservationSpec:
    return ObservationSpec(
        n_ref=n,
        m_hist=m,
        wings=4,
        frequency_hz=40.0,
        amplitudes_rad=tuple([60.0 * DEG] * 4),
        phases_rad=(0.0, 0.0, math.pi, math.pi),
        dt_s=0.0005,
        torque_scale=0.5,
        controller=controller,
        supervisor_deg=supervisor_deg,
        supervisor_horizon_s=0.002,
        supervisor_kp=0.48,
        supervisor_kd=7e-4,
    )


def t(version: int, reward: float) -> Transition:
    return Transition(np.zeros(2, np.float32), np.zeros(4, np.float32), reward, np.zeros(2, np.float32), False, version)


def rewards(b) -> list:
    return [x.reward for x in b.transitions]


# -- batcher ------------------------------------------------------------------------------------


def test_batcher_cuts_by_size():
    m = RunMetrics()
    b = Batcher(3)
    assert b.push(t(1, 0.0), m) is None
    assert b.push(t(1, 1.0), m) is None
    out = b.push(t(1, 2.0), m)
    assert out is not None and rewards(out) == [0.0, 1.0, 2.0] and out.policy_version == 1
    assert len(b) == 0
    one = Batcher(1)
    assert rewards(one.push(t(1, 5.0), m)) == [5.0]
    assert rewards(one.push(t(2, 6.0), m)) == [6.0]
    with pytest.raises(ConfigError):
        Batcher(0)


def test_batcher_cuts_by_version_change_one_version_per_batch():
    m = RunMetrics()
    b = Batcher(4)
    b.push(t(1, 0.0), m)
    b.push(t(1, 1.0), m)
    out = b.push(t(2, 2.0), m)
    assert (out.policy_version, rewards(out)) == (1, [0.0, 1.0])
    assert len(b) == 1, "the new version's transition starts the next batch"
    two = Batcher(2)
    two.push(t(1, 0.0), m)
    out = two.push(t(3, 1.0), m)
    assert (out.policy_version, rewards(out)) == (1, [0.0])
    out = two.push(t(3, 2.0), m)
    assert (out.policy_version, rewards(out)) == (3, [1.0, 2.0])
    # A long mixed stream: every batch holds one version, nothing lost, order kept.
    rng = np.random.default_rng(0)
    b = Batcher(5)
    batches, version = [], 1
    for i in range(500):
        if rng.random() < 0.05:
            version += 1
        out = b.push(t(version, float(i)), m)
        if out is not None:
            batches.append(out)
    last = b.flush(m)
    batches.append(last)
    assert all({x.policy_version for x in bb.transitions} == {bb.policy_version} for bb in batches)
    assert all(1 <= len(bb) <= 5 for bb in batches)
    assert [r for bb in batches for r in rewards(bb)] == [float(i) for i in range(500)]


def test_batcher_attaches_metrics_at_the_cut():
    m = RunMetrics()
    b = Batcher(2)
    b.push(t(1, 0.0), m)
    out = b.push(t(1, 0.0), m)
    assert out.avg_reward is None, "unset before the first step, never 0.0"
    assert out.env_steps == 0
    m.record(0.5, [0.0, 0.0, 0.0, 2.0], True)
    m.record(0.25, [0.0] * 4, False)
    b.push(t(1, 0.0), m)
    out = b.push(t(1, 0.0), m)
    assert out.avg_reward == 0.375 and out.env_steps == 2
    assert (out.progress.terminations, out.progress.damage_events) == (1, 1)
    assert b.flush(m) is None


# -- sequence numbers ---------------------------------------------------------------------------


def test_sequence_numbers_from_last_acknowledged():
    s = Sequencer(1, 0)
    assert [s.next(), s.next()] == [1, 2]
    s.skip_past(10)
    assert s.next() == 11
    s.skip_past(5)
    assert s.next() == 12, "never goes back"
    assert Sequencer(1, 41).next() == 42


def test_sequence_exhaustion_is_an_error_not_a_wrap():
    s = Sequencer(7, U64_MAX - 2)
    assert s.next() == U64_MAX - 1
    assert s.next() == U64_MAX
    for _ in range(2):
        with pytest.raises(SequenceExhausted) as e:
            s.next()
        assert e.value.permanent
    with pytest.raises(SequenceExhausted):
        Sequencer(7, U64_MAX).next()
    s = Sequencer(7, 3)
    s.skip_past(U64_MAX)
    with pytest.raises(SequenceExhausted):
        s.next()


# -- supervisor ---------------------------------------------------------------------------------


def test_supervisor_rule_on_synthetic_values():
    sup = SafetySupervisor.from_spec(spec())
    assert sup is not None
    th = 60.0 * DEG
    assert sup.threshold_rad == th and sup.horizon_s == 0.002
    calm = [10 * DEG, -5 * DEG, 0.0, 59 * DEG]
    assert not sup.must_override(calm, [0.0] * 4)
    # |E| beyond the threshold on one wing.
    assert sup.must_override([0.0, 0.0, -61 * DEG, 0.0], [0.0] * 4)
    # E inside, but the 2 ms prediction crosses it: 55° + 3000°/s · 2 ms = 61°.
    assert sup.must_override([0.0, 55 * DEG, 0.0, 0.0], [0.0, 3000 * DEG, 0.0, 0.0])
    # Moving back toward the reference does not trigger: 55° − 6°.
    assert not sup.must_override([0.0, 55 * DEG, 0.0, 0.0], [0.0, -3000 * DEG, 0.0, 0.0])
    e, ed = [1.0, -0.5, 0.25, 0.0], [10.0, 0.0, -20.0, 1.0]
    assert sup.brake(e, ed) == pytest.approx([0.48 * 1.0 + 7e-4 * 10.0, -0.24, 0.12 - 0.014, 7e-4])
    assert SafetySupervisor.from_spec(spec(controller="none")) is None, "pure SAC: no supervisor"
    assert SafetySupervisor.from_spec(spec(supervisor_deg=None)) is None


def test_supervisor_check_uses_reference_and_measured_rate():
    s = spec()
    sup = SafetySupervisor.from_spec(s)
    ref = Reference(s)
    k = 3
    r = ref.angles(ref.time(k))
    rate = ref.rates(ref.time(k))
    # On the reference, moving with it: no override.
    assert sup.check(ref, k, r, rate) is None
    # 70° behind on wing 1: override, brake = kp·E + kd·Ė.
    phi = list(r)
    phi[0] -= 70 * DEG
    brake = sup.check(ref, k, phi, rate)
    assert brake is not None
    assert brake[0] == pytest.approx(0.48 * 70 * DEG)
    assert brake[1:] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)


# -- observation --------------------------------------------------------------------------------


def test_observation_layout_and_normalisation():
    # The Rust unit test `layout_order_and_normalisation` (n = m = 2).
    s = spec(n=2, m=2)
    b = ObservationBuilder(s)
    b.record([0.5, 0.0, 0.0, 0.0], [0.1] * 4)
    b.record([0.25, 0.0, 0.0, 0.0], [0.2] * 4)
    o = b.build(2)
    assert o.dtype == np.float32 and o.shape == (s.obs_dim,) == (24,)
    a = s.amplitudes_rad[0]
    assert abs(float(o[0]) - b.reference.angles(3 * 0.0005)[0] / a) < 1e-6
    assert abs(float(o[8]) - 0.2 / a) < 1e-6, "most recent angle first"
    assert abs(float(o[12]) - 0.1 / a) < 1e-6
    assert o[16] == 0.5, "most recent torque first, / 0.5"
    assert o[20] == 1.0
    # Reset: m copies of the rest angle, zero torques.
    b.reset([0.3, 0.2, 0.1, 0.0])
    o = b.build(0)
    assert np.allclose(o[8:16], np.tile(np.float32([0.3, 0.2, 0.1, 0.0]) / np.float32(a), 2))
    assert not o[16:].any()
    with pytest.raises(ValueError):
        b.record([0.0] * 3, [0.0] * 4)


def test_observation_exact_float_operations():
    # The value is f32(A·sin(ω·t + ϕ) / |A|) computed in float64, t = (k + j)·dt.
    s = spec()
    b = ObservationBuilder(s)
    k = 12345
    o = b.build(k)
    w = 2.0 * math.pi * 40.0
    for j in range(1, 4):
        tt = float(k + j) * 0.0005
        for i in range(4):
            want = np.float32(s.amplitudes_rad[i] * math.sin(w * tt + s.phases_rad[i]) / abs(s.amplitudes_rad[i]))
            assert o[4 * (j - 1) + i] == want


# -- metrics ------------------------------------------------------------------------------------


def test_running_average_best_and_target():
    m = RunMetrics(target=0.5)
    assert (m.avg(), m.first500(), m.last500()) == (None, None, None)
    for _ in range(2000):
        m.record(1.0, [0.0] * 4, False)
    assert m.avg() == 1.0 and m.best_avg == 1.0 and m.steps_to_target is None
    for _ in range(2000):
        m.record(0.25, [0.0] * 4, False)
    assert m.avg() == pytest.approx(0.25) and m.best_avg == pytest.approx(0.25)
    assert m.steps_to_target == 2000 + math.floor(2000 * 2 / 3) + 1
    for _ in range(2000):
        m.record(2.0, [0.0] * 4, False)
    assert m.best_avg == pytest.approx(0.25)
    p = m.progress()
    assert p.best_avg_reward == m.best_avg and p.damage_events == 0
