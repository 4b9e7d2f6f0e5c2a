"""Transition upload with acknowledgement and resend, in a background thread.

The delivery semantics are ``crates/concerto-client/src/uploader.rs``'s:

- transitions are cut into batches (:class:`~concerto_bench.batcher.Batcher`: N transitions or a
  policy-version change) on the control thread, with the run metrics at the cut;
- the upload thread numbers each batch when it first sends it, from the learner's last
  acknowledged sequence + 1, and keeps it until it is acknowledged (an acknowledgement means: in
  replay and in the learner's write-ahead log);
- batches go out on one ``PushStream``, at most ``max_in_flight`` unacknowledged while connected,
  acknowledgements are matched to them in order;
- a broken stream, an acknowledgement that does not come within ``ack_deadline`` or a restarted
  learner means: back off (jittered), connect again, register again with the lease held, drop
  what the learner says it has (``last_sequence``), resend the rest in order;
- a batch the learner refuses as invalid (``INVALID_ARGUMENT``) is dropped — it would be refused
  again — and counted (``rejected_batches``/``rejected_transitions``) and logged at ERROR;
- an acknowledgement with ``finished`` ends the upload: the experiment takes no more, and what
  was unsent is counted in ``unwanted_transitions``.

**A full buffer never stops the control loop.** Memory is bounded: at most ``buffer_batches``
batches are held (handed over and not yet acknowledged). A bench cannot wait — its 0.5 ms slots
go on whether or not the learner keeps up — so with the default ``surplus="drop_oldest"``,
handing a batch over to a full buffer (:meth:`Uploader.add`, :meth:`Uploader.flush`) never
waits: the **oldest held batch that has not been sent yet** is dropped to make room. A batch that
was ever sent is never dropped (the learner may have stored it; only its acknowledgement or the
learner's ``last_sequence`` after a reconnect settles it), nor is an acknowledged one; if every
held batch has been sent, the batch being handed over is dropped instead. Every drop is counted
(``dropped_batches``/``dropped_transitions``) and logged (at WARNING when dropping starts, at
INFO when the buffer has room again). Because a batch is numbered only when it is first sent, a
dropped batch never had a sequence number: the learner sees no gap. ``surplus="wait"`` is the
old behaviour: the hand-over **blocks** the caller until there is room (the control loop waits
between slots, paced by the learner; nothing is dropped). With the defaults (1024 batches of 64
transitions of 36 floats) the buffer is about 20 MB: a learner that is away for about a minute
fits in it (65,536 transitions; an interleaved 2 kHz loop makes 1,000 a second).

The counters add up exactly (this process's transitions; :class:`UploadStatus`)::

    handed_over_transitions == acked_own_transitions + pending_transitions
                               + dropped_transitions + rejected_transitions + unwanted_transitions

i.e. ``dropped_transitions == handed_over − acked_own − pending − rejected − unwanted``. Every
transition :meth:`Uploader.add` accepted is in exactly one of: acknowledged (this process's
batches; a duplicate acknowledgement counts once, its batch was stored by an earlier send of
this process), held (the partial batch, handed-over batches, batches in flight), dropped for lack
of room, refused by the learner, or not wanted (the experiment had finished, or the upload was
stopped). A consistent snapshot is :meth:`Uploader.status`.
"""

from __future__ import annotations

import enum
import logging
import math
import queue
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any, Callable, Deque, Dict, Iterator, List, Optional, Sequence

import grpc
import numpy as np

from ._proto import learner_pb2
from .batcher import Batch, Batcher, Transition
from .connection import BenchClient, Registration, backoff
from .errors import (
    PERMANENT_CODES,
    ConcertoError,
    ConfigError,
    PermanentError,
    UploadFailed,
    WorkerIdChanged,
    rpc_error,
)
from .metrics import RunMetrics
from .sequence import Sequencer

log = logging.getLogger("concerto_bench.uploader")


#: What a hand-over to a full buffer does (:attr:`UploadConfig.surplus`).
SURPLUS_DROP_OLDEST = "drop_oldest"
SURPLUS_WAIT = "wait"
SURPLUS_POLICIES = (SURPLUS_DROP_OLDEST, SURPLUS_WAIT)


@dataclass(frozen=True)
class UploadConfig:
    """Bounds of the upload (defaults: the Rust client's, but for ``surplus``)."""

    #: Transitions per batch (a version change cuts earlier).
    batch_size: int = 64
    #: Batches held (handed over, not yet acknowledged); beyond it, ``surplus`` decides.
    buffer_batches: int = 1024
    #: Unacknowledged batches in flight while connected.
    max_in_flight: int = 4
    #: How long to wait for the next acknowledgement before reconnecting, s.
    ack_deadline: float = 30.0
    #: How long :meth:`Uploader.stop` may spend flushing what is unacknowledged, s.
    flush_timeout: float = 5.0
    #: A hand-over to a full buffer: ``"drop_oldest"`` (never wait; drop the oldest held batch
    #: not sent yet, or the new one if all were sent; counted) or ``"wait"`` (block the caller
    #: until there is room: the learner paces the host, as the Rust worker's bench thread is).
    surplus: str = SURPLUS_DROP_OLDEST

    def __post_init__(self) -> None:
        self.validate()  # a bad value fails where it is written, not at the first full buffer

    def validate(self) -> None:
        if self.batch_size < 1 or self.buffer_batches < 1 or self.max_in_flight < 1:
            raise ConfigError(f"batch_size, buffer_batches and max_in_flight must be >= 1: {self}")
        if not (self.ack_deadline > 0 and self.flush_timeout >= 0):
            raise ConfigError(f"ack_deadline must be > 0 and flush_timeout >= 0: {self}")
        if self.surplus not in SURPLUS_POLICIES:
            raise ConfigError(
                f"surplus must be one of {', '.join(repr(p) for p in SURPLUS_POLICIES)}, "
                f"got {self.surplus!r}"
            )


@dataclass
class UploadStatus:
    """The upload's counters (a snapshot: :meth:`Uploader.status`). This process's transitions
    add up exactly (the module docstring)::

        dropped_transitions == handed_over_transitions - acked_own_transitions
                               - pending_transitions - rejected_transitions - unwanted_transitions
    """

    worker_id: int = 0
    #: The learner's count of this worker id's transitions in replay (all its processes, so
    #: not part of the identity above).
    acked_transitions: int = 0
    #: Transitions of this process's batches that are acknowledged, each batch once (duplicates
    #: included: a duplicate was stored by an earlier send whose acknowledgement was lost).
    acked_own_transitions: int = 0
    acked_batches: int = 0
    last_acked_sequence: int = 0
    #: The newest sequence number used (a batch is numbered when it is first sent).
    last_sent_sequence: int = 0
    #: Batches held: handed over and not sent yet, plus sent and unacknowledged.
    pending_batches: int = 0
    #: Transitions held and not acknowledged: the pending batches' and the partial batch's.
    pending_transitions: int = 0
    #: Held batches / ``buffer_batches``, 0..1 (1: the next hand-over meets the surplus policy).
    buffer_fill: float = 0.0
    #: Every transition :meth:`Uploader.add` accepted (this process), whatever became of it.
    handed_over_transitions: int = 0
    #: The older name of ``handed_over_transitions`` (the same number, kept for status files).
    sent_transitions: int = 0
    #: Handed-over batches the surplus policy dropped (never sent) for lack of room.
    dropped_batches: int = 0
    dropped_transitions: int = 0
    #: Batches the learner refused as invalid (dropped: they would be refused again).
    rejected_batches: int = 0
    rejected_transitions: int = 0
    #: Resent batches the learner already had.
    duplicate_acks: int = 0
    reconnects: int = 0
    #: Policy version of the newest acknowledged batch.
    policy_version: int = 0
    latest_version_seen: int = 0
    env_steps: int = 0
    #: The learner said the experiment reached its max_env_steps.
    experiment_finished: bool = False
    #: Transitions not sent because the experiment had finished (the learner would refuse them)
    #: or because the upload was stopped before they were handed to the upload thread.
    unwanted_transitions: int = 0
    #: The permanent error that stopped the upload, if any.
    error: Optional[str] = None

    def as_dict(self) -> Dict[str, Any]:
        return asdict(self)


class _Phase(enum.Enum):
    DONE = "done"  # everything acknowledged and the host closed, or the experiment finished
    RECONNECT = "reconnect"
    STOPPED = "stopped"


_END = object()  # a push stream's end (normal or error), posted by its reader


class Uploader:
    """One host's upload to one experiment, continuing after ``registration``.

    The control thread calls :meth:`record_step` every env step and :meth:`add` for every
    finished transition; neither touches the network, and with the default
    ``surplus="drop_oldest"`` neither waits for the learner (a full buffer drops the oldest batch
    not sent yet, counted: the module docstring). :meth:`start` starts the upload thread;
    :meth:`close` hands over the last partial batch and waits until everything is acknowledged.
    ``on_ack(status, latest_version)`` runs on the upload thread after every acknowledgement
    (e.g. to wake a :class:`~concerto_bench.policy.PolicyWatcher`); keep it short.
    """

    def __init__(
        self,
        client: BenchClient,
        registration: Registration,
        experiment: str,
        worker_name: Optional[str] = None,
        worker_id: int = 0,
        config: UploadConfig = UploadConfig(),
        on_ack: Optional[Callable[[UploadStatus, int], None]] = None,
        metrics: Optional[RunMetrics] = None,
    ) -> None:
        config.validate()
        if not worker_name and worker_id != registration.worker_id:
            worker_id = registration.worker_id
        self.config = config
        self.experiment = experiment
        self.worker_name = worker_name
        self.worker_id = registration.worker_id
        self._fixed_id = 0 if worker_name else worker_id
        self.obs_dim = registration.obs_dim
        self.act_dim = registration.act_dim
        self.metrics = metrics if metrics is not None else RunMetrics()
        self._client = client
        self._lease = registration.lease
        # The learner's count of this worker id's env steps at this process's first
        # registration: the host's own count (from 0) is sent on top of it, so a restarted host
        # continues the experiment's count (a reconnect's registration does not move it).
        self._env_steps_base = registration.env_steps
        self._seq = Sequencer(registration.worker_id, registration.last_sequence)
        self._on_ack = on_ack
        self._cv = threading.Condition()
        # Everything below is guarded by _cv. A held batch is in exactly one of: _inbox (handed
        # over, not sent: the surplus policy may drop it), _encoding (being numbered and encoded
        # for its first send, outside the lock) or _pending (sent at least once, unacknowledged:
        # never dropped for room). The partial batch is in _batcher.
        self._batcher = Batcher(config.batch_size)
        self._inbox: Deque[Batch] = deque()
        self._encoding: Optional[Batch] = None
        self._pending: Deque[learner_pb2.TransitionBatch] = deque()
        self._dropping = 0  # batches dropped since the buffer last had room (for the log)
        self._host_done = False
        self._stop = False
        self._error: Optional[BaseException] = None
        self._attempt = 0
        self._thread: Optional[threading.Thread] = None
        self._status = UploadStatus(
            worker_id=registration.worker_id,
            acked_transitions=registration.accepted_transitions,
            last_acked_sequence=registration.last_sequence,
            last_sent_sequence=registration.last_sequence,
            experiment_finished=registration.finished,
        )

    # -- the control thread's side ---------------------------------------------------------------

    def record_step(self, cost: float, errors: Sequence[float], terminated: bool = False) -> None:
        """One env step's score (eq 98's r and the errors after the step): the running average
        and the progress the next batch carries."""
        self.metrics.record(cost, errors, terminated)

    def add(self, t: Transition) -> bool:
        """Hand over a finished transition. Returns ``False`` if the experiment has finished (the
        transition is counted in ``unwanted_transitions``, not sent); ``True`` otherwise, also
        when the batch it completes met a full buffer (then the surplus policy dropped a batch,
        counted in ``dropped_*``). Never waits for the learner with ``surplus="drop_oldest"``;
        with ``surplus="wait"`` it blocks, between slots, while ``buffer_batches`` batches are
        held. Raises :class:`UploadFailed` once the upload stopped on a permanent error, and
        ``ValueError`` for a transition the learner would refuse (wrong sizes, non-finite values,
        an action outside [-1, 1])."""
        self._check(t)
        with self._cv:
            self._raise_if_failed()
            self._status.handed_over_transitions += 1
            if self._status.experiment_finished:
                self._status.unwanted_transitions += 1
                return False
            # The batcher is cut under the lock too, so a status snapshot never sees a
            # transition twice or not at all (the identity holds in every snapshot).
            batch = self._batcher.push(t, self.metrics)
            if batch is not None:
                return self._submit(batch, self._hand_over_deadline())
            return True

    def add_transition(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        done: bool,
        policy_version: int,
    ) -> bool:
        """:meth:`add` from the six fields."""
        return self.add(Transition(obs, action, reward, next_obs, done, policy_version))

    def flush(self) -> None:
        """Hand over the partial batch now (e.g. before a pause); waits, or not, as :meth:`add`."""
        with self._cv:
            self._flush(self._hand_over_deadline())

    @property
    def finished(self) -> bool:
        """The experiment is finished: the host should stop its bench."""
        with self._cv:
            return self._status.experiment_finished

    @property
    def dropped_transitions(self) -> int:
        """``status().dropped_transitions``, without the lock or a snapshot: cheap enough for the
        control loop to read every slot (an int read is atomic, and drops happen only in the
        hand-over, i.e. on the thread that reads it)."""
        return self._status.dropped_transitions

    @property
    def error(self) -> Optional[BaseException]:
        """The permanent error that stopped the upload, if any."""
        with self._cv:
            return self._error

    def status(self) -> UploadStatus:
        """A consistent snapshot of the counters (taken under the lock: the identity of the
        module docstring holds in it exactly)."""
        with self._cv:
            return self._snapshot()

    def _snapshot(self) -> UploadStatus:
        """:meth:`status` (under the lock)."""
        s = UploadStatus(**asdict(self._status))
        held = self._held_batches()
        s.pending_batches = held
        s.pending_transitions = (
            sum(len(b) for b in self._inbox)
            + (len(self._encoding) if self._encoding is not None else 0)
            + sum(m.count for m in self._pending)
            + len(self._batcher)
        )
        s.buffer_fill = held / self.config.buffer_batches
        s.sent_transitions = s.handed_over_transitions
        return s

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> "Uploader":
        """Start the upload thread (idempotent)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="concerto-uploader", daemon=True)
            self._thread.start()
        return self

    def close(self, timeout: Optional[float] = None) -> bool:
        """Hand over the partial batch, then wait (at most ``timeout`` s; ``None``: as long as
        it takes, reconnecting meanwhile) until everything is acknowledged or the experiment
        finished. Returns whether nothing is left unacknowledged; raises :class:`UploadFailed`
        if the upload stopped on a permanent error. The host is done, so the last batch waits
        for room (within ``timeout``) whatever ``surplus`` says; only if none came by then does
        the surplus policy drop (counted)."""
        until = None if timeout is None else time.monotonic() + timeout
        self.start()
        with self._cv:
            self._flush(until)
            self._host_done = True
            self._cv.notify_all()
        assert self._thread is not None
        self._thread.join(None if until is None else max(0.0, until - time.monotonic()))
        with self._cv:
            self._raise_if_failed()
            return self._held_batches() == 0

    def stop(self) -> None:
        """Stop now: flush what can be acknowledged within ``flush_timeout``, then end the
        thread. What is left stays counted in ``pending_batches``."""
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(self.config.flush_timeout + self.config.ack_deadline)

    # -- internals: hand-over (control thread, under the lock) ----------------------------------

    def _check(self, t: Transition) -> None:
        obs = np.asarray(t.obs, dtype=np.float32).reshape(-1)
        nxt = np.asarray(t.next_obs, dtype=np.float32).reshape(-1)
        act = np.asarray(t.action, dtype=np.float32).reshape(-1)
        if obs.size != self.obs_dim or nxt.size != self.obs_dim or act.size != self.act_dim:
            raise ValueError(
                f"transition sizes obs {obs.size}, next_obs {nxt.size}, action {act.size}; "
                f"the experiment has obs_dim {self.obs_dim}, act_dim {self.act_dim}"
            )
        if not (np.isfinite(obs).all() and np.isfinite(nxt).all() and np.isfinite(act).all()):
            raise ValueError("non-finite value in a transition's obs, next_obs or action")
        if np.abs(act).max(initial=0.0) > 1.0:
            raise ValueError(f"action {act.tolist()} outside [-1, 1]")
        if not math.isfinite(float(t.reward)):
            raise ValueError(f"non-finite reward {t.reward}")
        t.obs, t.next_obs, t.action = obs, nxt, act

    def _hand_over_deadline(self) -> Optional[float]:
        """How long the control loop's hand-over may wait for room: not at all, or (``wait``)
        as long as it takes."""
        return None if self.config.surplus == SURPLUS_WAIT else 0.0

    def _held_batches(self) -> int:
        return len(self._inbox) + (self._encoding is not None) + len(self._pending)

    def _flush(self, until: Optional[float]) -> None:
        batch = self._batcher.flush(self.metrics)
        if batch is not None:
            self._submit(batch, until)

    def _submit(self, batch: Batch, until: Optional[float]) -> bool:
        """Put a cut batch into the buffer: wait for room until ``until`` (monotonic; ``None``:
        no limit, ``0``: no wait), then, if there is still none, apply the drop policy."""
        while (
            self._held_batches() >= self.config.buffer_batches
            and self._error is None
            and not self._status.experiment_finished
            and not self._stop
        ):
            left = 0.5 if until is None else until - time.monotonic()
            if left <= 0:
                break
            self._cv.wait(min(left, 0.5))
        if self._status.experiment_finished or self._stop:
            self._status.unwanted_transitions += len(batch)
            return False
        if self._held_batches() >= self.config.buffer_batches:
            self._drop_for(batch)
        else:
            if self._dropping:
                log.info(
                    "upload buffer has room again after %d batches were dropped (%d dropped in all)",
                    self._dropping,
                    self._status.dropped_batches,
                )
                self._dropping = 0
            self._inbox.append(batch)
        self._cv.notify_all()
        # After the batch is placed: if the upload failed meanwhile, it stays counted (held).
        self._raise_if_failed()
        return True

    def _drop_for(self, batch: Batch) -> None:
        """The buffer is full: drop the oldest batch not sent yet (the front of the inbox: a
        sent batch may already be stored, so it stays until its acknowledgement) and hold
        ``batch`` instead; if every held batch was sent, drop ``batch`` itself."""
        if self._inbox:
            victim = self._inbox.popleft()
            self._inbox.append(batch)
        else:
            victim = batch
        self._status.dropped_batches += 1
        self._status.dropped_transitions += len(victim)
        if not self._dropping:
            log.warning(
                "upload buffer full (%d batches held, the learner is behind): dropping the oldest "
                "unsent batch for each new one (surplus=%s)",
                self._held_batches(),
                self.config.surplus,
            )
        self._dropping += 1

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise UploadFailed(f"the upload stopped: {self._error}") from self._error

    # -- internals: the upload thread (every method below runs there) ------------------------

    def _run(self) -> None:
        try:
            first = True
            while True:
                if not first and not self._reconnect():
                    break
                first = False
                phase = self._connected()
                if phase is not _Phase.RECONNECT:
                    break
        except PermanentError as e:
            log.error("upload stopped: %s", e)
            with self._cv:
                self._error = e
                self._status.error = str(e)
                self._cv.notify_all()
        except Exception as e:  # a bug: never let the thread die unseen
            log.exception("upload thread crashed")
            with self._cv:
                self._error = e
                self._status.error = f"internal error: {e!r}"
                self._cv.notify_all()
        finally:
            self._client.close()

    def _encode(self, b: Batch, seq: int) -> learner_pb2.TransitionBatch:
        """``b`` as the message numbered ``seq`` (outside the lock: a quarter of a millisecond
        for 64 transitions, which the control thread must not wait for)."""
        ts = b.transitions
        m = learner_pb2.TransitionBatch(
            experiment_id=self.experiment,
            worker_id=self.worker_id,
            sequence=seq,
            policy_version=b.policy_version,
            count=len(ts),
            env_steps=self._env_steps_base + b.env_steps,
            lease=self._lease,
        )
        m.obs.extend(np.concatenate([t.obs for t in ts]).tolist())
        m.action.extend(np.concatenate([t.action for t in ts]).tolist())
        m.reward.extend([float(np.float32(t.reward)) for t in ts])
        m.next_obs.extend(np.concatenate([t.next_obs for t in ts]).tolist())
        m.done.extend([bool(t.done) for t in ts])
        if b.avg_reward is not None:
            m.avg_reward = b.avg_reward
        p = b.progress
        m.progress.damage_events = p.damage_events
        m.progress.terminations = p.terminations
        if p.best_avg_reward is not None:
            m.progress.best_avg_reward = p.best_avg_reward
        if p.steps_to_target is not None:
            m.progress.steps_to_target = p.steps_to_target
        if p.first500_mean_abs_error_deg is not None:
            m.progress.first500_mean_abs_error_deg = p.first500_mean_abs_error_deg
        if p.last500_mean_abs_error_deg is not None:
            m.progress.last500_mean_abs_error_deg = p.last500_mean_abs_error_deg
        return m

    def _send_new(self, outgoing: "queue.SimpleQueue[Any]", limit: int) -> int:
        """Number, encode and send handed-over batches, oldest first, while fewer than
        ``limit`` are pending (called under the lock; released while encoding). Numbering at the
        first send means a batch the surplus policy drops never had a number. Returns how many
        were sent."""
        sent = 0
        while self._inbox and len(self._pending) < limit:
            seq = self._seq.next()  # before it leaves the inbox: an exhausted sequence leaves
            b = self._inbox.popleft()  # the batch held, not lost
            self._encoding = b  # still held, but no longer the surplus policy's to drop
            self._cv.release()
            try:
                m = self._encode(b, seq)
            finally:
                self._cv.acquire()
                self._encoding = None
            self._pending.append(m)
            outgoing.put(m)
            self._status.last_sent_sequence = seq
            self._status.env_steps = b.env_steps
            sent += 1
        return sent

    def _finish(self) -> None:
        """The experiment is finished: what is held is not wanted (under the lock)."""
        s = self._status
        s.experiment_finished = True
        s.unwanted_transitions += sum(m.count for m in self._pending)
        s.unwanted_transitions += sum(len(b) for b in self._inbox)
        self._pending.clear()
        self._inbox.clear()
        self._cv.notify_all()
        log.info("the experiment is finished; %d transitions not sent", s.unwanted_transitions)

    def _reconnect(self) -> bool:
        """Back off, connect and register again with the lease held. ``False``: stopped, or the
        experiment finished. Meanwhile handed-over batches wait in the inbox, unnumbered (the
        surplus policy may drop the oldest of them); the pending ones are kept for the resend."""
        while True:
            until = time.monotonic() + backoff(self._attempt)
            with self._cv:
                while True:
                    if self._stop:
                        return False
                    left = until - time.monotonic()
                    if left <= 0:
                        break
                    self._cv.wait(left)
                self._attempt += 1
                self._status.reconnects += 1
            old, self._client = self._client, self._client.reconnect()
            old.close()
            try:
                r = self._client.register(
                    self.experiment, self.worker_name, self._fixed_id, self._lease
                )
            except ConcertoError as e:
                if e.permanent:
                    raise
                log.info("reconnect: %s", e)
                continue
            with self._cv:
                if r.worker_id != self.worker_id:
                    raise WorkerIdChanged(
                        f"worker {self.worker_name or self._fixed_id} was worker id "
                        f"{self.worker_id}, the learner now answers {r.worker_id}"
                    )
                if r.finished:
                    self._finish()
                    return False
                if r.lease != self._lease:
                    self._lease = r.lease
                    for m in self._pending:
                        m.lease = r.lease
                while self._pending and self._pending[0].sequence <= r.last_sequence:
                    m = self._pending.popleft()
                    self._status.acked_own_transitions += m.count
                    self._status.acked_batches += 1
                self._status.acked_transitions = r.accepted_transitions
                self._status.last_acked_sequence = r.last_sequence
                self._seq.skip_past(r.last_sequence)
                log.info(
                    "reconnected: worker_id=%d last_sequence=%d, resending %d batches",
                    r.worker_id,
                    r.last_sequence,
                    len(self._pending),
                )
                self._cv.notify_all()
                return True

    def _connected(self) -> _Phase:
        """One push stream: resend what is unacknowledged, then stream new batches and match the
        acknowledgements to them in order."""
        outgoing: "queue.SimpleQueue[Any]" = queue.SimpleQueue()
        events: Deque[Any] = deque()

        def requests() -> Iterator[learner_pb2.TransitionBatch]:
            while True:
                m = outgoing.get()
                if m is None:
                    return
                yield m

        try:
            responses = self._client.push_stream(requests())
        except grpc.RpcError as e:
            log.info("push stream refused: %s", e)
            return _Phase.RECONNECT

        def read() -> None:
            try:
                for ack in responses:
                    with self._cv:
                        events.append(ack)
                        self._cv.notify_all()
                end: Any = None
            except grpc.RpcError as e:
                end = e
            with self._cv:
                events.append((_END, end))
                self._cv.notify_all()

        reader = threading.Thread(target=read, name="concerto-acks", daemon=True)
        flush_until: Optional[float] = None
        try:
            with self._cv:
                for m in self._pending:
                    outgoing.put(m)
                last_progress = time.monotonic()
            reader.start()
            with self._cv:
                while True:
                    now = time.monotonic()
                    if self._stop and flush_until is None:
                        flush_until = now + self.config.flush_timeout
                    if flush_until is not None and (
                        now >= flush_until or (not self._pending and not self._inbox)
                    ):
                        return _Phase.STOPPED
                    if self._host_done and not self._pending and not self._inbox:
                        return _Phase.DONE
                    window = min(self.config.max_in_flight, self.config.buffer_batches)
                    had = len(self._pending)
                    if self._send_new(outgoing, window) and had == 0:
                        last_progress = time.monotonic()
                    if events:
                        ev = events.popleft()
                        if isinstance(ev, tuple) and ev and ev[0] is _END:
                            return self._stream_ended(ev[1])
                        if not self._acknowledged(ev):
                            return _Phase.RECONNECT
                        last_progress = time.monotonic()
                        if self._on_ack is not None:
                            snapshot = self._snapshot()
                            self._cv.release()
                            try:
                                self._on_ack(snapshot, int(ev.latest_version))
                            finally:
                                self._cv.acquire()
                        if ev.finished:
                            self._finish()
                            return _Phase.DONE
                        continue
                    if self._pending and now - last_progress > self.config.ack_deadline:
                        log.info(
                            "no acknowledgement within %.0f s; reconnecting", self.config.ack_deadline
                        )
                        return _Phase.RECONNECT
                    self._cv.wait(0.25)
        finally:
            outgoing.put(None)
            responses.cancel()

    def _stream_ended(self, err: Optional[grpc.RpcError]) -> _Phase:
        """The push stream ended (under the lock): reconnect, drop a rejected batch, or fail."""
        if err is None:
            log.info("push stream ended by the learner; reconnecting")
            return _Phase.RECONNECT
        e = rpc_error("push_stream", err)
        if e.code == grpc.StatusCode.INVALID_ARGUMENT and self._pending:
            # The learner refused the oldest unacknowledged batch; nothing of it was stored and it
            # would be refused again.
            m = self._pending.popleft()
            self._status.rejected_batches += 1
            self._status.rejected_transitions += m.count
            log.error("batch %d rejected (%d transitions dropped): %s", m.sequence, m.count, e.message)
            return _Phase.RECONNECT
        if e.code in PERMANENT_CODES:
            raise e  # PermanentRpcError
        log.info("push stream ended: %s", e)
        return _Phase.RECONNECT

    def _acknowledged(self, ack: learner_pb2.PushAck) -> bool:
        """Book an acknowledgement (under the lock); ``False`` if it is not for the oldest
        unacknowledged batch."""
        self._attempt = 0
        st = self._status
        st.latest_version_seen = max(st.latest_version_seen, int(ack.latest_version))
        if not self._pending:
            log.warning("acknowledgement of sequence %d with nothing pending", ack.sequence)
            return True
        front = self._pending[0]
        if front.sequence != ack.sequence:
            log.warning(
                "out-of-order acknowledgement: expected %d, got %d; reconnecting",
                front.sequence,
                ack.sequence,
            )
            return False
        self._pending.popleft()
        if ack.duplicate:
            st.duplicate_acks += 1
        st.acked_transitions = int(ack.worker_accepted_transitions)
        st.acked_own_transitions += front.count
        st.acked_batches += 1
        st.last_acked_sequence = int(ack.sequence)
        st.policy_version = int(front.policy_version)
        self._cv.notify_all()
        return True
