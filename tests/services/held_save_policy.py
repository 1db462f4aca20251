"""The policy server, except that a save waits at a gate before it writes the demonstrations beside the model.

Used by ``test_journal_crash.py`` to hold a realtime save in the middle of its write (off the control thread)
while corrections arrive. The gate is a FIFO the test made at ``<--model>.gate``: the save blocks opening it
for reading until the test opens it for writing and closes it. Everything else is ``services.policy_server``.
"""

from __future__ import annotations

import sys

from services import policy_server


def _held(save_demos):
    def held(path, *args, **kwargs):
        gate = str(path).removesuffix(".demos.npz") + ".gate"
        with open(gate, "rb") as fh:  # blocks until the test opens the FIFO's other end
            fh.read()
        return save_demos(path, *args, **kwargs)
    return held


if __name__ == "__main__":
    policy_server.save_demos = _held(policy_server.save_demos)
    raise SystemExit(policy_server.main(sys.argv[1:]))
