"""Slow control requests do not stop control (real processes on loopback).

- A render does not stop the plant's physics. Counted in robot time: the states the plant publishes while
  its answer to a large ``render`` is outstanding. A plant that drew the picture on its own thread published
  none in that time (physics stopped with it).
- A save whose write is stuck (``held_save_policy``'s gate stands for a hung network file system) does not
  stop the realtime policy's commands, and completes once the write can go on. A policy that wrote the file
  on its control thread sent no command until the write ended.
"""

from __future__ import annotations

import os
import threading
import time


from .procs import Inbox, Mesh, wait_alive
from .test_teleop_to_policy import publish_states


def test_the_plant_keeps_stepping_while_it_renders(tmp_path):
    mesh = Mesh(1)
    try:
        mesh.start(0, "services.plant", "--scene", "free", "--clock", "realtime", "--rate", "100",
                   "--data-dir", str(tmp_path), log=tmp_path / "plant.log")
        with mesh.node() as node:
            times: list[float] = []
            lock = threading.Lock()

            def on_state(_k, m):
                with lock:
                    times.append(float(m["t"]))

            node.subscribe(node.keys.state, "state", on_state)
            wait_alive(node, ["plant"], timeout=120)
            deadline = time.monotonic() + 60
            while len(times) < 20 and time.monotonic() < deadline:
                time.sleep(0.02)
            assert len(times) >= 20, "no states from the plant"
            during = []
            for _ in range(3):  # each render: the robot time that passed between the request and its answer
                with lock:
                    before = times[-1]
                reply = node.request(node.keys.sim_ctl("render"), {"path": "big.png", "width": 1280,
                                                                   "height": 960}, timeout=120)
                with lock:
                    after = times[-1]
                assert reply.get("ok") and reply["path"] == "big.png", reply
                during.append(after - before)
            assert (tmp_path / "big.png").stat().st_size > 0
            # the realtime plant steps 1 s of robot time per wall second; a render takes ~0.1-1 s
            assert max(during) >= 0.05, f"robot time during a render: {during} s (physics stopped while drawing)"
    finally:
        mesh.stop()


def test_a_stuck_save_does_not_stop_the_commands(model_file, tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    os.mkfifo(data / "stuck.npz.gate")  # held_save_policy's gate: the save's write waits there
    mesh = Mesh(1)
    stop = threading.Event()
    try:
        mesh.start(0, "tests.services.held_save_policy", "--clock", "realtime", "--load", str(model_file), "--execute",
                   "--data-dir", str(data), "--no-journal", log=tmp_path / "policy.log")
        with mesh.node() as node:
            cmds = Inbox()
            node.subscribe(node.keys.cmd_impedance, "impedance", cmds)
            publisher = threading.Thread(target=publish_states, args=(node, stop), daemon=True)
            publisher.start()
            wait_alive(node, ["policy"], timeout=120)
            cmds.wait_for(lambda k, m: m["mode"] == "impedance", timeout=60)
            replies: list = []

            def ask() -> None:
                try:
                    replies.append(node.request(node.keys.policy_ctl("save"), {"path": "stuck.npz"}, timeout=90))
                except Exception as exc:  # the refusal comes back as an error reply
                    replies.append(exc)

            status = Inbox()
            node.subscribe(node.keys.policy_status, "policy_status", status)
            asker = threading.Thread(target=ask, daemon=True)
            asker.start()
            # the policy began the save, whose write now waits at the gate
            status.wait_for(lambda k, m: m["counters"].get("saves_started", 0) >= 1, timeout=60)
            start = len(cmds.snapshot())
            cmds.wait_for(lambda k, m: True, timeout=60, start=start + 50)  # 50 commands meanwhile
            assert not replies, f"the save was answered before its write could end: {replies}"
            assert not (data / "stuck.npz").exists()
            with open(data / "stuck.npz.gate", "wb"):  # let the write go on
                pass
            asker.join(timeout=90)
            assert replies and isinstance(replies[0], dict) and replies[0].get("ok"), replies
            assert (data / "stuck.npz").is_file()
            after = len(cmds.snapshot())
            cmds.wait_for(lambda k, m: True, timeout=60, start=after + 10)  # and it still commands
            stop.set()
            publisher.join(timeout=10)  # before the node (and its publisher) is closed
    finally:
        stop.set()
        mesh.stop()
