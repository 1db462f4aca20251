"""A plant, restarted under a running policy, stays in hold until it is told to resume (issue 18, item 6).

Real processes on 127.0.0.1: the simulated plant (realtime, free scene) and the policy server executing a
saved reach. The plant is killed and started again while the policy keeps commanding; the new plant must
not follow those commands until ``plant/ctl/resume``. Bounded by message counts and deadlines, not by
wall-clock thresholds.
"""

from __future__ import annotations

import dataclasses
import signal
import threading

import numpy as np

from services.keys import Keys
from services.plant.hold import reason_code

from .procs import Inbox, Mesh, wait_alive

PLANT = ("services.plant", "--scene", "free", "--clock", "realtime")
HELD_STATES = 60  # states of the restarted plant checked while the policy keeps commanding


def test_a_restarted_plant_holds_until_resume_while_the_policy_commands(model_file, tmp_path):
    mesh = Mesh(2)
    try:
        plant = mesh.start(0, *PLANT, log=tmp_path / "plant.log")
        mesh.start(1, "services.policy.server", "--clock", "realtime", "--load", str(model_file), "--execute",
                   log=tmp_path / "policy.log")
        with mesh.node() as node:
            states, cmds = Inbox(), Inbox()
            node.subscribe(node.keys.state, "state", states)
            node.subscribe(node.keys.cmd_impedance, "impedance", cmds)
            wait_alive(node, ["plant", "policy"], timeout=180)  # a loaded machine starts slowly
            # the policy resumed the first plant when it started executing: the arm moves
            states.wait_for(lambda k, m: not m["safe_hold"], timeout=60)

            plant.send_signal(signal.SIGKILL)
            plant.wait(timeout=10)
            n0 = len(states.snapshot())
            mesh.start(0, *PLANT, log=tmp_path / "plant2.log")
            # the new plant's robot time starts again near 0
            _, first = states.wait_for(lambda k, m: m["t"] < 0.5, timeout=60, start=n0)
            i0 = next(i for i, (_, m) in enumerate(states.snapshot()) if i >= n0 and m is first)
            c0 = len(cmds.snapshot())
            # the policy keeps commanding the restarted plant: ten commands (at load 12 they took longer than the
            # 60 states' 0.6 s of the realtime plant's clock), and at least HELD_STATES states, all held
            cmds.wait_for(lambda k, m: True, timeout=60, start=c0 + 9)
            states.wait_for(lambda k, m: m["t"] >= first["t"] + (HELD_STATES - 1) * 0.01, timeout=60, start=i0)
            held = [m for _, m in states.snapshot()[i0:]]
            assert all(m["safe_hold"] and reason_code(m["hold_reason"]) == "not_resumed" for m in held), \
                {m["hold_reason"] for m in held}
            assert all(m["mode"] == "hold" for m in held)
            drift = max(float(np.linalg.norm(m["tcp_pos"] - first["tcp_pos"])) for m in held)
            assert drift < 1e-3, drift  # the executing policy's attractor is not followed

            # an explicit resume, then the policy's next (fresh) command moves the arm again
            reply = node.request(Keys().plant_ctl("resume"), timeout=20)
            assert reply["ok"], reply
            n1 = len(states.snapshot())
            _, moving = states.wait_for(lambda k, m: not m["safe_hold"], timeout=60, start=n1)
            assert moving["hold_reason"] == ""
            states.wait_for(lambda k, m: np.linalg.norm(m["tcp_pos"] - first["tcp_pos"]) > 5e-3, timeout=60,
                            start=n1)
    finally:
        mesh.stop()


def _served(plant, max_time_s: float):
    """A PlantService on loopback around ``plant``, resumed, with a watcher of its status."""
    from services.plant.service import PlantConfig, PlantService
    from services.session import Node

    mesh = Mesh(1)
    node, watcher = Node("plant", mesh.options(0)), mesh.node()
    service = PlantService(node, plant, PlantConfig(scene=plant.scene, clock="realtime", max_time_s=max_time_s))
    service.hold_policy.resume(0)
    return node, watcher, service


def test_a_state_that_cannot_be_sent_holds_and_the_plant_keeps_running():
    """A non-finite force estimate makes the state unsendable: the send is caught, the plant holds and runs."""
    from sim_bridge import SimPlant

    class Unsendable(SimPlant):
        broken = True

        def reading(self):
            r = super().reading()
            if self.broken:
                r["f_ext"] = np.array([np.inf, 0.0, 0.0])
            return r

    plant = Unsendable("free")
    node, watcher, service = _served(plant, 0.3)
    try:
        status = Inbox()
        watcher.subscribe(watcher.keys.plant_status, "plant_status", status)
        service.run(threading.Event())  # 30 ticks of robot time; it must return, not raise
        assert service.counters["ticks"] == 30
        assert service.counters["send_errors"] == 30  # every state failed, and each was caught
        assert service.safe_hold and reason_code(service.hold_reason) == "send_failed"
        _, st = status.wait_for(lambda k, m: reason_code(m["hold_reason"]) == "send_failed", timeout=30)
        assert st["safe_hold"] and st["counters"]["send_errors"] >= 1
        # sendable again: the plant publishes, but holds until it is resumed
        plant.broken = False
        service.cfg = dataclasses.replace(service.cfg, max_time_s=0.6)
        service.run(threading.Event())
        assert service.counters["send_errors"] == 30 and service.counters["ticks"] == 60
        assert service.safe_hold and reason_code(service.hold_reason) == "send_failed"
    finally:
        watcher.close()
        node.close()


def test_a_force_of_1e305_n_neither_kills_the_plant_nor_sends_time_back():
    """The force is infinite, MuJoCo resets the unstable simulation: the plant resets its scene, holds, runs on.

    (A hand target 1e305 m away no longer does this: the hand's force is bounded, tests/sim_bridge/test_hand.py.)"""
    from sim_bridge import SimPlant

    plant = SimPlant("free")
    node, watcher, service = _served(plant, 0.3)
    try:
        plant.sim.apply_force([1e305, 0.0, 0.0])
        service.run(threading.Event())
        assert service.counters["ticks"] == 30 and abs(plant.time - 0.3) < 1e-9  # robot time never went back
        assert service.safe_hold and reason_code(service.hold_reason) == "plant_fault", service.hold_reason
        start = np.asarray(SimPlant("free").reading()["tcp_pos"])
        assert np.linalg.norm(plant.reading()["tcp_pos"] - start) < 1e-2  # the scene was reset and holds
    finally:
        watcher.close()
        node.close()
