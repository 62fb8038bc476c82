import threading
import time

import pytest

from gvdepth_ros.ordering import InOrder


def test_turns_follow_ticket_order_whichever_finishes_first():
    order = InOrder()
    tickets = [order.ticket() for _ in range(4)]
    sent = []

    def worker(ticket, delay):
        time.sleep(delay)
        with order.turn(ticket):
            sent.append(ticket)

    # the later tickets finish their "inference" first
    threads = [threading.Thread(target=worker, args=(t, d)) for t, d in zip(tickets, (0.3, 0.2, 0.1, 0.0))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(5)
    assert sent == [0, 1, 2, 3]
    assert order.in_flight == 0


def test_a_ticket_given_up_without_a_turn_releases_the_later_ones():
    order = InOrder()
    first, second = order.ticket(), order.ticket()
    entered = threading.Event()

    def later():
        with order.turn(second):
            entered.set()

    thread = threading.Thread(target=later)
    thread.start()
    assert not entered.wait(0.2), "the second frame must wait for the first"
    order.done(first)  # the first frame was rejected: nothing to publish
    assert entered.wait(2)
    thread.join(2)
    order.done(first)  # twice is harmless
    assert order.in_flight == 0


def test_a_failing_body_still_releases_its_ticket():
    order = InOrder()
    ticket = order.ticket()
    with pytest.raises(RuntimeError):
        with order.turn(ticket):
            raise RuntimeError("publish failed")
    with order.turn(order.ticket()):  # would block forever if the first were still held
        pass
    assert order.in_flight == 0
