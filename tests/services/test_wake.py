"""The policy server's realtime wake-up (services.policy.wake.Wake): an auto-reset signal.

What the control loop relies on: a signal given before the wait is not lost, is consumed by the wait that sees
it, several signals before one wait wake it once, and a signal from another thread wakes a blocked waiter.
"""

from __future__ import annotations

import threading

from services.policy.wake import Wake


def test_a_signal_is_kept_until_a_wait_consumes_it():
    w = Wake()
    assert w.wait(0.0) is False
    w.set()
    assert w.wait(0.0) is True
    assert w.wait(0.0) is False  # consumed
    assert w.wait(-1.0) is False  # a negative timeout is a poll, never an error


def test_signals_before_one_wait_wake_it_once():
    w = Wake()
    for _ in range(5):
        w.set()
    assert w.wait(0.0) is True
    assert w.wait(0.0) is False


def test_a_signal_from_another_thread_wakes_a_blocked_waiter():
    w, started, got = Wake(), threading.Event(), []

    def waiter():
        started.set()
        got.append(w.wait(30.0))

    t = threading.Thread(target=waiter)
    t.start()
    assert started.wait(10.0)
    w.set()
    t.join(30.0)
    assert not t.is_alive() and got == [True]
