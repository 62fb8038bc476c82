"""The node's worker pool, without ROS: the queue policies, in-order turns, failures and shutdown all counted."""
from __future__ import annotations

import threading
import time

import pytest

from gvdepth_ros.workers import WorkerPool


def make_pool(workers: int, hold: threading.Event | None = None, fail_on: set | None = None):
    done, out, drops, failures = [], [], [], []

    def process(item, ticket):
        if hold is not None:
            hold.wait(5.0)
        if fail_on and item in fail_on:
            raise RuntimeError(f"frame {item}")
        time.sleep(0.01 * (item % 3))  # later frames may finish first
        with pool.turn(ticket):
            out.append(item)
        done.append(item)

    pool = WorkerPool(workers, process, lambda item, err: failures.append((item, str(err))),
                      lambda reason, detail, log: drops.append(reason))
    return pool, out, drops, failures


def wait_for(condition, timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            raise AssertionError("timed out")
        time.sleep(0.005)


def test_every_frame_is_processed_in_arrival_order_under_queue_policy_all():
    pool, out, drops, failures = make_pool(3, fail_on={4})
    for i in range(12):
        pool.submit(i, "all", 100)
    wait_for(lambda: len(out) + len(failures) == 12)
    pool.stop()
    assert out == [i for i in range(12) if i != 4] and failures == [(4, "frame 4")] and drops == []


def test_latest_sheds_waiting_frames_and_all_sheds_the_oldest_beyond_the_queue_size():
    hold = threading.Event()
    pool, out, drops, _ = make_pool(1, hold)
    pool.submit(0, "latest", 1)
    wait_for(lambda: pool.waiting() == 0)  # the worker holds frame 0
    for i in (1, 2, 3):
        pool.submit(i, "latest", 1)
    assert drops == ["busy", "busy"] and pool.waiting() == 1
    for i in (4, 5, 6):
        pool.submit(i, "all", 2)
    assert drops == ["busy", "busy", "queue_full", "queue_full"] and pool.waiting() == 2
    hold.set()
    wait_for(lambda: len(out) == 3)
    assert out == [0, 5, 6]
    pool.stop()


def test_stop_counts_the_frames_still_queued():
    hold = threading.Event()
    pool, out, drops, _ = make_pool(1, hold)
    for i in range(4):
        pool.submit(i, "all", 10)
    wait_for(lambda: pool.waiting() == 3)
    threading.Timer(0.2, hold.set).start()
    pool.stop()
    assert drops.count("shutdown") == 3 and out == [0]
    with pytest.raises(ValueError, match="at least one worker"):
        WorkerPool(0, lambda *a: None, lambda *a: None, lambda *a: None)
