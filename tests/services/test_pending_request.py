"""``Node.request_later``: a control request whose answer is polled, never waited for (two sessions on 127.0.0.1)."""

from __future__ import annotations

import threading

import pytest

from services.session import Node

from .procs import Mesh, wait_alive

POLLS, PERIOD_S = 400, 0.01  # at most 4 s of polling


def _poll(pending):
    """The reply once polled, or the ConnectionError that ended the request; the polls it took before."""
    pause = threading.Event()
    for i in range(POLLS):
        try:
            reply = pending.poll()
        except ConnectionError as exc:
            return exc, i
        if reply is not None:
            return reply, i
        pause.wait(PERIOD_S)
    raise AssertionError(f"neither a reply nor an error within {POLLS} polls")


def test_reply_no_service_and_a_service_that_does_not_answer():
    mesh = Mesh(1)
    held: list = []
    with Node("server", mesh.options(0)) as server, mesh.node() as asker:
        server.serve("ilosa/test/ctl/echo", lambda req: {"got": req["x"]})
        hanging = server.session.declare_queryable("ilosa/test/ctl/hang", held.append)
        wait_alive(asker, ["server"], timeout=30)
        for _ in range(50):  # until the queryables' declarations have reached the asker
            reply, _ = _poll(asker.request_later("ilosa/test/ctl/echo", {"x": 3}, timeout=5.0))
            if not isinstance(reply, ConnectionError):
                break
        assert reply == {"ok": True, "got": 3}

        err, _ = _poll(asker.request_later("ilosa/test/ctl/nobody", timeout=5.0))
        assert isinstance(err, ConnectionError) and "no service answered" in str(err)

        pending = asker.request_later("ilosa/test/ctl/hang", timeout=0.5)
        assert pending.poll() is None  # asked, and not answered: the poll returns at once
        err, polls = _poll(pending)
        assert held and isinstance(err, ConnectionError) and "Timeout" in str(err)
        assert polls >= 10  # it was pending for the timeout's length (0.5 s at 10 ms a poll, at the least)
        with pytest.raises(ConnectionError):  # and it stays ended
            pending.poll()
        for q in held:
            q.drop()
        hanging.undeclare()
