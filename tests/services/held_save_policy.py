"""The policy server, except that its first save waits at a gate before it writes the model file.

Used to hold a realtime save in the middle of its write (off the control thread), standing for a hung
network file system: ``test_journal_crash.py`` (corrections arrive meanwhile), ``test_control_on_time.py``
(commands go on meanwhile) and ``test_temp_files.py`` (the job is abandoned at ``--job-timeout``). The gate
is a FIFO the test made at ``<model path>.gate``: the save blocks opening it for reading until the test
opens it for writing and closes it. Later saves pass. Everything else is ``services.policy.server``.
"""

from __future__ import annotations

import sys
import threading

from services.policy import server as policy_server
from services.policy import store

_first = threading.Lock()


def _held(create_temp):
    def held(beside, *args, **kwargs):
        if _first.acquire(blocking=False):  # the first save only; never released
            with open(f"{beside}.gate", "rb") as fh:  # blocks until the test opens the FIFO's other end
                fh.read()
        return create_temp(beside, *args, **kwargs)
    return held


if __name__ == "__main__":
    store.create_temp = _held(store.create_temp)  # the model store writes the file
    raise SystemExit(policy_server.main(sys.argv[1:]))
