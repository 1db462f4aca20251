"""The realtime policy answers each state once, when it arrives (real processes on loopback).

States come every 40 ms (25 Hz) to a policy server at ``--rate 100``. A server ticking on its own 100 Hz
timer with the newest state answered each state about four times (the same ``state_seq`` on up to four
commands); answering on arrival sends exactly one command per state. Counted, not timed: the states are
numbered, and the test asserts that no ``state_seq`` is answered twice and that nearly all are answered.
"""

from __future__ import annotations

import collections
import threading

from .messages import VALID
from .procs import Inbox, Mesh, wait_alive
from .test_teleop_to_policy import X0

N_STATES = 60


def test_each_state_gets_one_command(model_file, tmp_path):
    mesh = Mesh(1)
    try:
        mesh.start(0, "services.policy.server", "--clock", "realtime", "--rate", "100", "--load", str(model_file),
                   "--execute", "--no-journal", log=tmp_path / "policy.log")
        with mesh.node() as node:
            cmds = Inbox()
            node.subscribe(node.keys.cmd_impedance, "impedance", cmds)
            node.serve(node.keys.plant_ctl("resume"), lambda _req: {"hold_reason": ""})
            wait_alive(node, ["policy"], timeout=120)
            port = node.sender(node.keys.state, "state")
            msg = {k: v for k, v in VALID["state"].items() if k != "seq"}
            msg.update(tcp_pos=X0.tolist(), clock="realtime", mode="impedance")
            stop = threading.Event()
            first = port.send({**msg, "t": 0.0})  # until the server answers, so that it is executing
            cmds.wait_for(lambda k, m: m["mode"] == "impedance", timeout=60)
            sent = []
            for i in range(N_STATES):
                sent.append(port.send({**msg, "t": 0.04 * (i + 1)}))
                stop.wait(0.04)
            cmds.wait_for(lambda k, m: m["state_seq"] == sent[-1], timeout=30)
            stop.wait(0.2)  # a timer-driven server would answer the last state again within 0.1 s
        answers = collections.Counter(m["state_seq"] for _, m in cmds.snapshot() if m["state_seq"] > first)
        twice = {s: n for s, n in answers.items() if n > 1}
        assert not twice, f"states answered more than once: {twice}"
        assert set(answers) <= set(sent)
        assert len(answers) >= 0.9 * N_STATES, f"only {len(answers)} of {N_STATES} states answered"
    finally:
        mesh.stop()
