"""Control stays on time under a feedback flood (real plant and policy processes, realtime, loopback).

The policy server applies at most MAX_FEEDBACK_PER_TICK (8) feedback increments per tick and sums the
rest of a burst into the last one, so a burst of 20,000 costs a tick no more than eight messages. Measured in robot time: the
commands the plant receives answer states whose robot times ``t`` advance by one period (10 ms) per
tick; the test asserts that no two consecutive commands during and after the burst are further apart
than one period plus BOUND_S.

BOUND_S = 0.5 s: decoding and validating 20,000 messages takes the policy's Zenoh thread about one
second of CPU, during which the control thread competes with it for the GIL, which CPython hands over
every 5 ms (``sys.getswitchinterval``), so a tick is delayed by a few switch intervals, not by the
burst; the rest is room for two CI cores shared by the plant's 1 kHz physics, the test's own sender
and the scheduler (on a machine loaded 20-fold, gaps of 0.1-0.3 s were seen without any burst). Before this change every message of the burst was a
correction applied in one tick: the prober measured a gap of at least 6 s for 20,000.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from services.policy.ingress import MAX_FEEDBACK_PER_TICK

from .procs import Inbox, Mesh, wait_alive

N_BURST = 20_000
PERIOD_S = 0.01
BOUND_S = 0.5


def test_a_burst_of_20000_feedback_messages_stops_commands_for_at_most_a_tick_plus_bound(model_file, tmp_path):
    mesh = Mesh(2)
    try:
        mesh.start(0, "services.plant", "--scene", "free", "--clock", "realtime", log=tmp_path / "plant.log")
        mesh.start(1, "services.policy.server", "--clock", "realtime", "--load", str(model_file), "--execute",
                   "--no-journal", log=tmp_path / "policy.log")
        with mesh.node() as node:
            wait_alive(node, ["plant", "policy"], timeout=120)
            cmds, status = Inbox(), Inbox()
            node.subscribe(node.keys.cmd_impedance, "impedance", cmds)
            node.subscribe(node.keys.policy_status, "policy_status", status)
            cmds.wait_for(lambda k, m: m["mode"] == "impedance" and m["state_seq"] >= 0, timeout=60)
            cmds.wait_for(lambda k, m: True, timeout=60, start=len(cmds.snapshot()) + 100)  # settled
            n0 = len(cmds.snapshot())
            _, st0 = status.wait_for(lambda k, m: True, timeout=30, start=len(status.snapshot()))
            fb = node.sender(node.keys.teleop_feedback, "feedback", block=True)
            sent = threading.Event()

            def burst():
                for _ in range(N_BURST):
                    fb.send({"t": 0.0, "state_seq": -1, "translation": [1e-5, 0.0, 0.0], "rotation": [0.0] * 3,
                             "source": "device", "buttons_seq": -1})
                sent.set()

            threading.Thread(target=burst, daemon=True).start()
            assert sent.wait(120)
            n1 = len(cmds.snapshot())
            cmds.wait_for(lambda k, m: True, timeout=30, start=n1 + 100)  # 100 commands after the burst
            def taken(m):  # feedback messages a tick took: applied, merged into another, or dropped as stale
                c = m["counters"]
                return (m["n_corrections"] + c.get("feedback_coalesced", 0) + c["feedback_dropped_stale"]
                        + c["feedback_refused"])

            def all_taken(_k, m):
                return taken(m) - taken(st0) == N_BURST

            _, st1 = status.wait_for(all_taken, timeout=60, start=len(status.snapshot()))
        times = np.array([m["t"] for _, m in cmds.snapshot()[n0:]])
        gaps = np.diff(times)
        print(f"burst of {N_BURST}: {len(times)} commands, largest gaps in robot time {np.sort(gaps)[-5:]} s")
        assert len(times) > 100 and gaps.max() <= PERIOD_S + BOUND_S, (gaps.max(), np.sort(gaps)[-5:])
        # every message was received and merged, none applied on its own
        applied = st1["n_corrections"] - st0["n_corrections"]
        assert 0 < applied <= MAX_FEEDBACK_PER_TICK * len(times), applied  # bounded per tick, not one per message
        assert all(p.poll() is None for p in mesh.procs)
    finally:
        mesh.stop()
