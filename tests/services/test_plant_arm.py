"""What the real arms share (services.plant.arm.ArmService), on a real Zenoh session on loopback: the resume and
its refusals, the fault latch, and the command ingress stamped in robot time. The backends' own tests
(tests/ros2_bridge, tests/franka) run it behind their transports; this one provokes each rule once, cheaply."""

from __future__ import annotations

import logging
import threading

from services.plant.arm import ArmService
from services.plant.envelope import envelope_for
from services.plant.hold import HoldConfig, HoldReason
from services.plant.shaping import SafetyLimits
from services.session import Node

from ..polling import wait_for
from .messages import VALID
from .procs import Mesh

log = logging.getLogger("test.plant_arm")


def _arm(node: Node, **kw) -> ArmService:
    return ArmService(node, log=log, hold=HoldConfig(command_timeout_s=0.1), limits=SafetyLimits(),
                      envelope=envelope_for("fr3"), rotational=30.0, status_hz=10.0, **kw)


def _plant_and_tester(mesh: Mesh, make) -> tuple[Node, Node, ArmService]:
    plant = Node("plant", mesh.options(0), log, alive=False)
    arm = make(plant)
    tester = mesh.node()
    seen = threading.Event()
    tester.watch_liveliness(tester.keys.alive("plant"), lambda _k, alive: alive and seen.set())
    plant.declare_alive()
    assert seen.wait(60.0), "the plant's token never came"
    return plant, tester, arm


def _resume(tester: Node) -> dict:
    return tester.request(tester.keys.plant_ctl("resume"), timeout=30.0)


def test_a_resume_is_refused_during_a_fault_and_for_the_backends_reason_and_void_across_a_fault():
    mesh = Mesh(1)
    why = [""]
    plant, tester, arm = _plant_and_tester(mesh, lambda n: _arm(n, clock=lambda: 0.0, refusal=lambda: why[0],
                                                                fault_hint="'recover' first"))
    try:
        arm.latch_fault("robot_error: reflex: cartesian_reflex", None)
        assert arm.hold.current.reason is HoldReason.PLANT_FAULT
        refused = _resume(tester)
        assert not refused.get("ok") and "cartesian_reflex" in str(refused) and "'recover' first" in str(refused)
        assert arm.take().resume is None
        arm.latch_fault("", None)  # the fault is gone: still latched until a resume and a fresh command
        assert arm.hold.current.reason is HoldReason.PLANT_FAULT
        why[0] = "the controller's stiffness is not set"
        refused = _resume(tester)
        assert not refused.get("ok") and "stiffness is not set" in str(refused)
        why[0] = ""
        assert _resume(tester).get("resumed") is True
        pending = arm.take().resume
        assert pending == 0
        arm.latch_fault("robot_error: reflex: again", pending)  # a fault in the same tick: the resume is void
        assert arm.hold.check(now=0.0, index=1, received_at=0.0).reason is HoldReason.PLANT_FAULT
    finally:
        tester.close()
        plant.close()


def test_a_plant_started_hold_only_never_resumes():
    mesh = Mesh(1)
    plant, tester, arm = _plant_and_tester(mesh, lambda n: _arm(n, clock=lambda: 0.0, hold_only=True))
    try:
        assert arm.hold.current.reason is HoldReason.HOLD_ONLY
        refused = _resume(tester)
        assert not refused.get("ok") and "--hold-only" in str(refused)
        assert arm.take().resume is None
    finally:
        tester.close()
        plant.close()


def test_commands_are_numbered_stamped_in_robot_time_and_a_malformed_one_is_counted_and_reported_at_once():
    mesh = Mesh(1)
    robot_t = [12.5]
    invalid: list[str] = []
    plant, tester, arm = _plant_and_tester(mesh, lambda n: _arm(n, clock=lambda: robot_t[0],
                                                                on_invalid=lambda c: invalid.append(c.detail)))
    try:
        key = tester.keys.cmd_impedance
        tester.sender(key, "impedance").send(dict(VALID["impedance"]))
        wait_for(lambda: arm.snapshot_counts()["commands"] == 1, 60.0, "the command to arrive")
        latest = arm.take()
        assert latest.index == 1 and latest.received_at == 12.5 and latest.command.valid
        robot_t[0] = 13.0
        tester.session.put(key, b"\x93not an impedance message")
        wait_for(lambda: arm.snapshot_counts()["commands_invalid"] == 1, 60.0, "the malformed command")
        latest = arm.take()
        assert latest.index == 2 and latest.received_at == 13.0 and not latest.command.valid
        assert len(invalid) == 1 and invalid[0]
        assert not latest.policy_alive  # no policy token seen: a real arm's default
    finally:
        tester.close()
        plant.close()

