"""Frames leave in the order they arrived, whichever inference worker finishes first.

With several inference workers, frame k+1 can finish before frame k; publishing it first would send stamps
backwards. Each frame takes a ticket when a worker picks it up; its outputs are sent inside
:meth:`InOrder.turn`, which waits until every earlier ticket is done (sent, or given up without output).
Pure Python with no rclpy import, so it is unit-tested in-process.
"""
from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager


class InOrder:
    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._issued = 0
        self._released = 0  # every ticket below this is done
        self._done: set[int] = set()  # done tickets at or above _released

    def ticket(self) -> int:
        """The next number; take it in arrival order (under the lock that orders the frames)."""
        with self._cond:
            self._issued += 1
            return self._issued - 1

    def done(self, ticket: int) -> None:
        """Ticket ``ticket`` leaves (or has left); calling it twice is harmless."""
        with self._cond:
            if ticket < self._released:
                return
            self._done.add(ticket)
            while self._released in self._done:
                self._done.remove(self._released)
                self._released += 1
            self._cond.notify_all()

    @contextmanager
    def turn(self, ticket: int) -> Iterator[None]:
        """Wait until every earlier ticket is done, run the body, then mark ``ticket`` done.

        Earlier tickets belong to frames other workers are running; each ends in :meth:`done` (its worker
        marks it in a ``finally``), so the wait is at most one inference.
        """
        with self._cond:
            while self._released < ticket:
                self._cond.wait()
        try:
            yield
        finally:
            self.done(ticket)

    @property
    def in_flight(self) -> int:
        with self._cond:
            return self._issued - self._released
