#!/usr/bin/env python3
"""A bench host fed by a recorded ``concerto simulate --trace`` CSV instead of a real bench.

Why a recording: its states are a real bench run (the Rust plant under the interleaved
controller), so the observations this host builds, the supervisor decisions it takes and the
transitions it uploads are what a host on a bench would produce — only the torques the policy
asks for are not applied (the recorded ones are). Everything else is the real thing: register by
name, the ObservationSpec from the learner, ONNX policies downloaded and swapped between slots,
stochastic actions, the safety supervisor, batches acknowledged, resent after a learner restart.

The slot loop mirrors ``crates/concerto-rollout/src/worker.rs``: at policy slot k (odd k when
interleaved) build the observation, finish the pending transition with it as next_obs, ask the
current policy for an action (once one has arrived) unless the supervisor takes the slot, and
keep it pending; after every step ``record(torque_k, phi_{k+1}, E_{k+1})`` and add r_{k+1} to the pending
transition's cost. A transition from slot k to slot k+2 gets reward = −mean(r_{k+1}, r_{k+2}).
The trace is replayed from its start (a new episode: reset) as often as N transitions need; a
transition pending at the end of the recording has no next observation and is counted in
``truncated_transitions``, not sent.

    python bench_host.py --learner http://127.0.0.1:50051 --experiment e1 --token-file token \\
        --trace t.csv --transitions 20000 --worker-name py-1 --status-file py-1.json [--realtime]

Pacing (``--pace``): ``learner`` (the default) hands transitions over with
``UploadConfig(surplus="wait")``: when the learner falls behind and the buffer is full, the slot
loop waits for it, so nothing is dropped; ``--speed`` paces the loop to a multiple of real time
(or not at all: 0). ``realtime`` (``--realtime``) is what a real bench must do: slot k starts at
t0 + k·dt and is due by t0 + (k+1)·dt, with dt the spec's ``dt_s`` (0.5 ms), on an absolute
schedule (a late slot does not shift the ones after it); the hand-over never waits
(``surplus="drop_oldest"``: a full buffer drops the oldest unsent batch, counted in
``dropped_transitions``), and every slot whose work ends after its deadline is counted in
``missed_deadlines`` (never hidden: Python with onnxruntime may not keep 2,000 slots a second).
The host then flies until N transitions it kept are acknowledged (dropped ones are replaced by
later ones).

Exit status: 0 once N transitions are acknowledged (or the experiment finished), 2 on a
permanent refusal (bad token, unknown experiment, name held by a live process), 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Set

import numpy as np

from concerto_bench import (
    DAMAGE_LIMIT_RAD,
    ConcertoError,
    ObservationBuilder,
    PolicySlot,
    PolicyWatcher,
    SafetySupervisor,
    Trace,
    Transition,
    UploadConfig,
    Uploader,
    connect,
)

log = logging.getLogger("bench_host")


@dataclass
class Pending:
    """A policy slot whose transition is not complete yet (worker.rs's ``Pending``)."""

    obs: np.ndarray
    action: np.ndarray
    version: int
    cost_sum: float = 0.0
    steps: int = 0

    def finish(self, next_obs: np.ndarray, done: bool) -> Transition:
        reward = float(np.float32(-(self.cost_sum / max(self.steps, 1))))
        return Transition(self.obs, self.action, reward, next_obs, done, self.version)


class HostCounters:
    """What the status file reports about the control loop (written by the loop only)."""

    def __init__(self) -> None:
        self.env_steps = 0
        self.trace_loops = 0
        self.policy_slots = 0
        self.slots_without_policy = 0
        self.supervisor_overrides = 0
        #: Policy slots where this host's supervisor and the recording's `owner` disagree, on
        #: rows where the recording's policy acted or was overridden (a check of the twin).
        self.supervisor_disagreements = 0
        self.truncated_transitions = 0
        self.onnx_versions_run: Set[int] = set()
        #: Largest |obs − the recording's obs column| (the Rust ObservationBuilder's value).
        self.obs_max_abs_diff: Optional[float] = None
        self.produced = 0
        #: --realtime: slots whose work ended after their deadline t0 + (k+1)·dt, and the
        #: largest lateness, s (None before the first slot or without --realtime).
        self.missed_deadlines = 0
        self.max_overrun_s: Optional[float] = None
        #: Wall time of the slot loop, s.
        self.loop_seconds = 0.0


class SlotClock:
    """``--realtime``'s wall-clock schedule: slot k starts at t0 + k·dt and is due by
    t0 + (k+1)·dt, t0 the first slot's start. Absolute, so lateness never accumulates into drift:
    after a late slot the next one starts at once, and the schedule catches up when slots are
    quicker than dt.

    It only sleeps: the learner (or the rest of the host) needs the other core. time.sleep wakes
    some 70 µs late on Linux; spinning the last 100 µs instead made starts punctual but did not
    reduce the missed deadlines (measured on 2 cores: those come from ms-long waits for a CPU,
    which a real-time priority, ``chrt -f``, cuts about fivefold), so it does not spin."""

    def __init__(self, dt: float) -> None:
        if not dt > 0:
            raise ValueError(f"slot period {dt} s")
        self.dt = dt
        self.t0: Optional[float] = None
        self.k = 0  # the slot under way (or next)

    def begin(self) -> None:
        """Wait for the current slot's start."""
        now = time.perf_counter()
        if self.t0 is None:
            self.t0 = now
            return
        ahead = self.t0 + self.k * self.dt - now
        if ahead > 0:
            time.sleep(ahead)

    def end(self) -> float:
        """The current slot's work is done: how late that is, s (negative: early); next slot."""
        assert self.t0 is not None, "end() before begin()"
        late = time.perf_counter() - (self.t0 + (self.k + 1) * self.dt)
        self.k += 1
        return late


class TraceBench:
    """The control loop over a recording; one call of :meth:`run` produces N transitions."""

    def __init__(
        self,
        trace: Trace,
        builder: ObservationBuilder,
        supervisor: Optional[SafetySupervisor],
        slot: PolicySlot,
        uploader: Uploader,
        rng: np.random.Generator,
        speed: float,
        stop: threading.Event,
        clock: Optional[SlotClock] = None,
    ) -> None:
        self.trace = trace
        self.builder = builder
        self.reference = builder.reference
        self.spec = builder.spec
        self.supervisor = supervisor
        self.slot = slot
        self.uploader = uploader
        self.rng = rng
        self.speed = speed
        self.stop = stop
        self.clock = clock
        self.c = HostCounters()

    def _emit(self, t: Transition) -> None:
        if self.uploader.add(t):
            self.c.produced += 1

    def _kept(self) -> int:
        """Transitions handed over and not dropped for lack of room (those count towards N)."""
        return self.c.produced - self.uploader.dropped_transitions

    def _end_slot(self) -> None:
        if self.clock is None:
            return
        late = self.clock.end()
        if late > 0:
            self.c.missed_deadlines += 1
        if self.c.max_overrun_s is None or late > self.c.max_overrun_s:
            self.c.max_overrun_s = late

    def _compare(self, k: int, obs: np.ndarray) -> None:
        if self.trace.obs is None:
            return
        ref = self.trace.obs[k]
        if np.isnan(ref).any():
            return
        d = float(np.max(np.abs(obs.astype(np.float64) - ref.astype(np.float64))))
        self.c.obs_max_abs_diff = d if self.c.obs_max_abs_diff is None else max(self.c.obs_max_abs_diff, d)

    def run(self, n: int) -> None:
        t0 = time.monotonic()
        try:
            self._run(n)
        finally:
            self.c.loop_seconds = time.monotonic() - t0

    def _run(self, n: int) -> None:
        tr = self.trace
        if len(tr) < 3:
            raise ValueError("the trace needs at least 3 rows")
        dt = self.spec.dt_s
        t0 = time.monotonic()
        while self._kept() < n and not self.stop.is_set() and not self.uploader.finished:
            self.builder.reset(tr.phi[0])
            pending: Optional[Pending] = None
            for k in range(len(tr) - 1):
                if self._kept() >= n or self.stop.is_set() or self.uploader.finished:
                    return
                if self.clock is not None:
                    self.clock.begin()
                step = int(tr.step[k])
                if self.spec.is_policy_slot(step):
                    self.c.policy_slots += 1
                    obs = self.builder.build(step)
                    self._compare(k, obs)
                    if pending is not None:
                        self._emit(pending.finish(obs, False))
                        pending = None
                        if self._kept() >= n:
                            return
                    brake = (
                        self.supervisor.check(self.reference, step, tr.phi[k], tr.phi_dot[k])
                        if self.supervisor is not None
                        else None
                    )
                    owner = tr.owner[k]
                    if owner in ("policy", "supervisor") and (brake is not None) != (owner == "supervisor"):
                        self.c.supervisor_disagreements += 1
                    current = self.slot.current()  # the swap point: between slots, one read
                    if current is None:
                        self.c.slots_without_policy += 1
                    elif brake is not None:
                        # The supervisor takes the slot: the policy did not act, no transition.
                        self.c.supervisor_overrides += 1
                    else:
                        policy, version = current
                        a = policy.act(obs, stochastic=True, rng=self.rng)
                        self.c.onnx_versions_run.add(version)
                        pending = Pending(obs, a, version)
                # The step: the recorded torque acted over [t_k, t_k+1); phi_{k+1} is measured.
                errors = self.reference.errors(step + 1, tr.phi[k + 1])
                self.builder.record(tr.torque[k], tr.phi[k + 1], errors)
                cost = float(tr.reward[k + 1])
                terminated = any(abs(e) > DAMAGE_LIMIT_RAD for e in errors)
                self.uploader.record_step(cost, errors, terminated)
                self.c.env_steps += 1
                if pending is not None:
                    pending.cost_sum += cost
                    pending.steps += 1
                if terminated:
                    if pending is not None:
                        self._emit(pending.finish(self.builder.build(step + 1), True))
                        pending = None
                    self._end_slot()
                    break
                self._end_slot()
                if self.clock is None and self.speed > 0 and self.c.env_steps % 20 == 0:
                    ahead = t0 + self.c.env_steps * dt / self.speed - time.monotonic()
                    if ahead > 0:
                        time.sleep(ahead)
            if pending is not None:
                self.c.truncated_transitions += 1
            self.c.trace_loops += 1


def write_json_atomic(path: Path, data: Dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def status_dict(
    uploader: Optional[Uploader], watcher: Optional[PolicyWatcher], bench: Optional[TraceBench], extra: Dict[str, Any]
) -> Dict[str, Any]:
    s = uploader.status() if uploader is not None else None
    c = bench.c if bench is not None else HostCounters()
    d: Dict[str, Any] = {
        "worker_id": s.worker_id if s else None,
        "acknowledged_sequence": s.last_acked_sequence if s else 0,
        "acknowledged_transitions": s.acked_own_transitions if s else 0,
        "learner_accepted_transitions": s.acked_transitions if s else 0,
        "sent_transitions": s.sent_transitions if s else 0,
        "handed_over_transitions": s.handed_over_transitions if s else 0,
        "pending_batches": s.pending_batches if s else 0,
        "pending_transitions": s.pending_transitions if s else 0,
        "buffer_fill": s.buffer_fill if s else 0.0,
        "dropped_batches": s.dropped_batches if s else 0,
        "dropped_transitions": s.dropped_transitions if s else 0,
        "acked_batches": s.acked_batches if s else 0,
        "duplicate_acks": s.duplicate_acks if s else 0,
        "rejected_batches": s.rejected_batches if s else 0,
        "rejected_transitions": s.rejected_transitions if s else 0,
        "reconnects": s.reconnects if s else 0,
        "latest_version_seen": s.latest_version_seen if s else 0,
        "experiment_finished": s.experiment_finished if s else False,
        "unwanted_transitions": s.unwanted_transitions if s else 0,
        "upload_error": s.error if s else None,
        "policy_versions_seen": list(watcher.versions_downloaded) if watcher else [],
        "policy_versions_rejected": list(watcher.rejected_versions) if watcher else [],
        "policy_watch_mode": ("poll" if watcher.polling else "watch") if watcher else None,
        "onnx_versions_run": sorted(c.onnx_versions_run),
        "env_steps": c.env_steps,
        "trace_loops": c.trace_loops,
        "policy_slots": c.policy_slots,
        "slots_without_policy": c.slots_without_policy,
        "supervisor_overrides": c.supervisor_overrides,
        "supervisor_disagreements": c.supervisor_disagreements,
        "truncated_transitions": c.truncated_transitions,
        "obs_max_abs_diff_vs_trace": c.obs_max_abs_diff,
        "produced_transitions": c.produced,
        "missed_deadlines": c.missed_deadlines,
        "max_slot_overrun_ms": None if c.max_overrun_s is None else c.max_overrun_s * 1e3,
        "loop_seconds": c.loop_seconds,
        "avg_reward": uploader.metrics.avg() if uploader is not None else None,
    }
    d.update(extra)
    return d


def parse_args(argv: Optional[List[str]] = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--learner", required=True, help="http://host:port or https://host:port")
    p.add_argument("--experiment", required=True, help="experiment id")
    p.add_argument("--token-file", help="bearer token file (first line)")
    p.add_argument("--tls-ca", help="PEM of the CA that signed the learner's certificate (https://)")
    p.add_argument("--tls-domain", help="name to check the learner's certificate against")
    p.add_argument("--trace", required=True, help="a `concerto simulate --trace` CSV")
    p.add_argument("--transitions", type=int, required=True, help="transitions to have acknowledged")
    p.add_argument("--worker-name", default=socket.gethostname(), help="default: the host name")
    p.add_argument("--batch", type=int, default=64, help="transitions per batch")
    p.add_argument("--buffer-batches", type=int, default=1024, help="unacknowledged batches held")
    p.add_argument("--status-file", help="JSON status, written every second and at exit")
    p.add_argument(
        "--pace",
        choices=("learner", "realtime"),
        help="learner (default): the hand-over waits when the buffer is full (surplus=wait), --speed "
        "paces the loop; realtime: every slot on the wall clock, the hand-over never waits "
        "(surplus=drop_oldest), missed deadlines counted",
    )
    p.add_argument("--realtime", action="store_true", help="= --pace realtime")
    p.add_argument(
        "--speed", type=float, help="--pace learner: multiple of real time (2 kHz), 0 = unpaced (default 1)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the exploration noise")
    p.add_argument("--ack-timeout", type=float, default=900.0, help="s to wait at the end for acknowledgements")
    p.add_argument("-v", "--verbose", action="store_true")
    a = p.parse_args(argv)
    if a.transitions < 1 or a.batch < 1:
        p.error("--transitions and --batch must be >= 1")
    if a.realtime and a.pace == "learner":
        p.error("--realtime is --pace realtime, not --pace learner")
    a.pace = "realtime" if a.realtime else (a.pace or "learner")
    if a.pace == "realtime" and a.speed is not None:
        p.error("--speed paces --pace learner; --pace realtime runs at real time")
    if a.speed is None:
        a.speed = 1.0
    return a


def main(argv: Optional[List[str]] = None) -> int:
    a = parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if a.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    status_path = Path(a.status_file) if a.status_file else None
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    uploader: Optional[Uploader] = None
    watcher: Optional[PolicyWatcher] = None
    bench: Optional[TraceBench] = None
    extra: Dict[str, Any] = {"worker_name": a.worker_name, "pace": a.pace, "exit": None}

    def write_status() -> None:
        if status_path is not None:
            write_json_atomic(status_path, status_dict(uploader, watcher, bench, extra))

    writer_stop = threading.Event()

    def status_loop() -> None:
        while not writer_stop.wait(1.0):
            try:
                write_status()
            except OSError as e:
                log.warning("status file: %s", e)

    code = 1
    try:
        trace = Trace.load(a.trace)
        client = connect(a.learner, ca=a.tls_ca, domain=a.tls_domain, token_file=a.token_file)
        reg = client.register_with_retry(a.experiment, a.worker_name)
        log.info(
            "registered: worker_id=%d last_sequence=%d accepted=%d latest_version=%d",
            reg.worker_id, reg.last_sequence, reg.accepted_transitions, reg.latest_version,
        )
        extra["worker_id"] = reg.worker_id
        if reg.finished:
            log.info("the experiment is finished; nothing to do")
            extra["exit"] = "experiment finished"
            code = 0
            return code
        spec = reg.observation
        if trace.obs_dim is not None and trace.obs_dim != spec.obs_dim:
            raise ValueError(f"the trace has {trace.obs_dim} obs columns, the experiment obs_dim {spec.obs_dim}")
        slot = PolicySlot()
        watcher = PolicyWatcher(client.config, a.experiment, slot, spec.obs_dim, reg.act_dim, rng_seed=a.seed)
        watcher.start()
        uploader = Uploader(
            client,
            reg,
            a.experiment,
            worker_name=a.worker_name,
            config=UploadConfig(
                batch_size=a.batch,
                buffer_batches=a.buffer_batches,
                # A real bench cannot wait for the learner; the learner-paced loop may.
                surplus="drop_oldest" if a.pace == "realtime" else "wait",
            ),
            on_ack=lambda _s, latest: watcher.wake() if latest > slot.version else None,
        ).start()
        threading.Thread(target=status_loop, name="status-file", daemon=True).start()
        bench = TraceBench(
            trace,
            ObservationBuilder(spec),
            SafetySupervisor.from_spec(spec),
            slot,
            uploader,
            np.random.default_rng(a.seed),
            a.speed,
            stop,
            SlotClock(spec.dt_s) if a.pace == "realtime" else None,
        )
        bench.run(a.transitions)
        if watcher.error is not None:
            log.error("policy watcher: %s", watcher.error)
        complete = uploader.close(timeout=a.ack_timeout)
        s = uploader.status()
        if s.experiment_finished:
            extra["exit"] = "experiment finished"
            code = 0
        elif complete and s.acked_own_transitions >= a.transitions:
            extra["exit"] = "done"
            code = 0
        else:
            extra["exit"] = (
                f"incomplete: {s.acked_own_transitions} of {a.transitions} acknowledged, "
                f"{s.pending_batches} batches pending, {s.dropped_transitions} transitions dropped"
            )
            code = 1
        log.info("%s", extra["exit"])
        return code
    except ConcertoError as e:
        log.error("%s", e)
        extra["exit"] = f"error: {e}"
        code = 2 if e.permanent else 1
        return code
    except (OSError, ValueError) as e:
        log.error("%s", e)
        extra["exit"] = f"error: {e}"
        return 1
    finally:
        writer_stop.set()
        if watcher is not None:
            watcher.stop()
        try:
            write_status()
        except OSError as e:
            log.warning("status file: %s", e)


if __name__ == "__main__":
    sys.exit(main())
