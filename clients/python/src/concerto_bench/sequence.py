"""Batch sequence numbers of one worker id (``concerto-client``'s ``Sequencer``): from the
learner's last acknowledged one on, strictly increasing, at most 2**64 − 1, never wrapping — a
wrapped number would be at or below the learner's ledger entry, acknowledged as a duplicate and
silently lost."""

from __future__ import annotations

from typing import Optional

from .errors import SequenceExhausted

U64_MAX = 2**64 - 1


class Sequencer:
    """Hands out the next batch's number."""

    def __init__(self, worker_id: int, last_acked: int) -> None:
        self.worker_id = worker_id
        self._next: Optional[int] = last_acked + 1 if last_acked < U64_MAX else None

    def next(self) -> int:
        """The next batch's number; :class:`SequenceExhausted` once 2**64 − 1 was used."""
        if self._next is None:
            raise SequenceExhausted(self.worker_id)
        n = self._next
        self._next = n + 1 if n < U64_MAX else None
        return n

    def skip_past(self, last_acked: int) -> None:
        """The learner (re-registered) has acknowledged up to ``last_acked``: never number at
        or below it (numbers never go back)."""
        if self._next is None:
            return
        if last_acked >= U64_MAX:
            self._next = None
        else:
            self._next = max(self._next, last_acked + 1)
