"""The node's inference workers: a queue of frames under the node's queue policy, threads that take them, and
the tickets that let their outputs leave in arrival order. No rclpy: the node hands in what to do with a frame.

The most recently idle worker takes the next frame, so below full load one thread does all the work (as a single
worker would) and the others join only when frames overlap; each runs its frame with the Predictor's intra-op
threads.
"""
from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from .ordering import InOrder


class WorkerPool:
    """``process(item, ticket)`` runs on one of ``workers`` threads for each submitted item; an exception it raises
    goes to ``failed(item, err)`` (the frame is counted there, never lost), and ``dropped(reason, detail, log)``
    hears of every frame the queue policy sheds. :meth:`turn` is the in-order section of a ticket."""

    def __init__(self, workers: int, process: Callable[[Any, int], None], failed: Callable[[Any, Exception], None],
                 dropped: Callable[[str, str, bool], None], name: str = "gvdepth-inference"):
        if workers < 1:
            raise ValueError(f"need at least one worker, got {workers}")
        self._process, self._failed, self._dropped = process, failed, dropped
        self._queue: deque = deque()
        self._wake = threading.Condition()
        self._idle: list[int] = []  # idle workers, most recent last (guarded by _wake)
        self._stopping = False
        self._order = InOrder()
        self._threads = [threading.Thread(target=self._work, args=(i,), name=f"{name}-{i}", daemon=True)
                         for i in range(workers)]
        for thread in self._threads:
            thread.start()

    def submit(self, item: Any, queue_policy: str, queue_size: int) -> None:
        """Queue ``item``: ``latest`` sheds every frame still waiting (busy), ``all`` the oldest beyond
        ``queue_size`` (queue_full)."""
        with self._wake:
            if queue_policy == "latest":
                while self._queue:
                    self._queue.popleft()
                    self._dropped("busy", "", False)
            elif len(self._queue) >= queue_size:
                self._queue.popleft()
                self._dropped("queue_full", f"queue_size={queue_size} frames waiting: dropped the oldest", True)
            self._queue.append(item)
            self._wake.notify_all()  # the waiting workers pick which of them takes it

    @contextmanager
    def turn(self, ticket: int) -> Iterator[None]:
        """Inside, every earlier ticket's frame has left (or failed)."""
        with self._order.turn(ticket):
            yield

    def waiting(self) -> int:
        with self._wake:
            return len(self._queue)

    def _work(self, index: int) -> None:
        while True:
            with self._wake:
                self._idle.append(index)
                while not self._stopping and not (self._queue and self._idle[-1] == index):
                    self._wake.wait()
                self._idle.remove(index)
                if self._stopping:
                    return
                item = self._queue.popleft()
                ticket = self._order.ticket()  # under the queue's lock: tickets follow arrival order
                if self._queue:
                    self._wake.notify_all()  # more frames wait (queue_policy all): the next idle worker
            try:
                self._process(item, ticket)
            except Exception as err:  # keep serving: a failure costs this frame only, and is counted
                self._failed(item, err)
            finally:
                self._order.done(ticket)  # a frame without output must not hold back the later ones

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop taking frames; each worker finishes the frame it holds, and frames still queued are counted as
        dropped (shutdown)."""
        with self._wake:
            self._stopping = True
            while self._queue:
                self._queue.popleft()
                self._dropped("shutdown", "", False)
            self._wake.notify_all()
        for thread in self._threads:
            thread.join(timeout=timeout_s)
