"""A button is never lost: one that arrives while the policy's newest state is stale waits for a fresh state.

Real processes on 127.0.0.1: a realtime policy server executing a model, fed states by the test. The states stop
(the plant late, a busy machine), so the newest one goes stale (``state_timeout_s`` 0.1 s); a goal press arrives
then. Before the fix the server threw it away on its next stale pass, uncounted; now the goal is marked on the next
fresh state. More than ``MAX_BUTTONS_PER_TICK`` waiting are counted (``buttons_dropped``) and logged.
"""

from __future__ import annotations

import signal
import time

import numpy as np

from services.policy.ingress import MAX_BUTTONS_PER_TICK

from .messages import VALID
from .procs import Inbox, Mesh, wait_alive

X0 = np.array([0.45, -0.1, 0.25])  # the first point of the conftest model's demonstration


def test_buttons_during_stale_states_are_applied_or_counted(model_file, tmp_path):
    mesh = Mesh(1)
    log = tmp_path / "policy.log"
    try:
        policy = mesh.start(0, "services.policy.server", "--clock", "realtime", "--load", str(model_file),
                            "--execute", "--model", str(tmp_path / "m.npz"), log=log)
        with mesh.node() as node:
            status, events = Inbox(), Inbox()
            node.subscribe(node.keys.policy_status, "policy_status", status)
            node.subscribe(node.keys.events("policy"), "event", events)
            node.serve(node.keys.plant_ctl("resume"), lambda _req: {})  # the plant's part: it resumes at once
            states = node.sender(node.keys.state, "state")
            buttons = node.sender(node.keys.teleop_buttons, "buttons")
            base = {k: v for k, v in VALID["state"].items() if k != "seq"}
            base.update(tcp_pos=X0.tolist(), clock="realtime", mode="impedance")
            t = [0.0]

            def fresh(n: int) -> None:
                for _ in range(n):
                    states.send({**base, "t": t[0]})
                    t[0] += 0.01
                    time.sleep(0.01)

            wait_alive(node, ["policy"])
            fresh(20)
            status.wait_for(lambda k, m: m["mode"] == "executing", timeout=30)
            time.sleep(0.5)  # no state for 0.5 s: the newest one is stale (> 0.1 s)
            n_stale = len(status.snapshot())
            buttons.send({"t": t[0], "state_seq": -1, "buttons": 1, "event": "goal", "source": "device"})
            time.sleep(0.5)  # the server passes over the stale state many times (once a 10 ms period)
            fresh(40)
            _, marked = events.wait_for(lambda k, m: m["name"] == "goal_marked", timeout=30)
            np.testing.assert_allclose(marked["detail"]["position"], X0)
            _, st = status.wait_for(lambda k, m: m["counters"]["goal_marks"] == 1, timeout=30, start=n_stale)
            assert st["counters"]["states_stale"] > 0 and st["counters"]["buttons_dropped"] == 0

            # more than the slots hold: the extra ones are counted and logged, the rest applied
            time.sleep(0.5)
            extra = 3
            for _ in range(MAX_BUTTONS_PER_TICK + extra):
                buttons.send({"t": t[0], "state_seq": -1, "buttons": 1, "event": "goal", "source": "device"})
            time.sleep(0.5)
            n = len(status.snapshot())
            fresh(40)
            _, st = status.wait_for(lambda k, m: m["counters"]["goal_marks"] > 1, timeout=30, start=n)
            assert st["counters"]["goal_marks"] == 1 + MAX_BUTTONS_PER_TICK
            assert st["counters"]["buttons_dropped"] == extra
            policy.send_signal(signal.SIGINT)
            policy.wait(timeout=60)
        assert log.read_text().count("dropped: 8 already wait for the next fresh state") == extra
    finally:
        mesh.stop()
