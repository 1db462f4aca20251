"""The one command handler of every backend (services.plant.arm.ArmService), on a real Zenoh session on loopback:
the resume and its refusals, the fault latch, and the command ingress stamped in robot time. The backends' own
tests (tests/ros2_bridge, tests/franka) run it behind their transports; this one provokes each rule once, cheaply,
on the bare handler and on the simulator's plant service (:data:`tests.services.messages.HANDLER_RULES`: the same
provocation gives the same hold reason and counter on the simulator as on the ROS 2 bridge and on FCI)."""

from __future__ import annotations

import logging
import threading

import msgpack
import numpy as np

from services.plant.arm import ArmService
from services.plant.envelope import envelope_for
from services.plant.hold import HoldConfig, HoldReason, reason_code
from services.plant.shaping import SafetyLimits
from services.session import Node

from ..polling import wait_for
from .messages import HANDLER_RULES, MALFORMED, VALID, nan_attractor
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



def _sim_service(mesh: Mesh, **cfg):
    """The simulator's plant service (free scene, realtime clock) on ``mesh`` node 0, running on its own thread."""
    from services.plant.service import PlantConfig, PlantService
    from sim_bridge import SimPlant

    plant = SimPlant("free")
    node = Node("plant", mesh.options(0), log)
    service = PlantService(node, plant, PlantConfig(scene="free", clock="realtime", max_time_s=60.0, **cfg))
    stop = threading.Event()
    thread = threading.Thread(target=service.run, args=(stop,), name="plant", daemon=True)
    thread.start()

    def close() -> None:
        stop.set()
        thread.join(timeout=30.0)
        service.close()
        node.close()
        plant.close()
    return service, close


def _resume_reply(node: Node) -> dict | None:
    """The plant's reply to a resume (None while its queryable is not there yet)."""
    try:
        return node.request(node.keys.plant_ctl("resume"), timeout=30.0)
    except ConnectionError:
        return None


def test_the_simulator_holds_and_counts_a_malformed_command_a_nan_attractor_and_a_stopped_policy_as_real_arms_do():
    """The ROS 2 bridge's ``test_non_finite_command_gives_a_hold`` and ``test_policy_leaving_gives_a_hold``, and
    FCI's ``test_malformed_and_nan_commands_never_reach_the_torque_loop``, on the simulator's plant service: each
    provocation of :data:`HANDLER_RULES` holds with its reason, counted by its counter; the commands that follow a
    bad one release it (it is not latched); the policy's loss latches."""
    mesh = Mesh(3)
    service, close = _sim_service(mesh)
    policy = Node("policy", mesh.options(1), log)
    watcher = Node("watcher", mesh.options(2), log)
    policy_closed = False
    lock = threading.Lock()
    states: list[dict] = []
    status: list[dict] = []
    answering = threading.Event()
    answering.set()
    cmd = policy.sender(policy.keys.cmd_impedance, "impedance")

    def answer(_key, st) -> None:  # hold where the arm is, 200 N/m: a valid command for every state
        with lock:
            states.append(st)
        if answering.is_set():
            cmd.send({**VALID["impedance"], "t": st["t"], "state_seq": st["seq"], "attractor": np.asarray(st["tcp_pos"]),
                  "stiffness": np.full(3, 200.0)})

    def on_status(_key, st) -> None:
        with lock:
            status.append(st)

    def reason_after(code: str, n: int) -> dict | None:
        with lock:
            return next((s for s in states[n:] if s["hold_reason"].startswith(code)), None)

    def counted(counter: str, value: int) -> dict | None:
        with lock:
            return next((s for s in status if s["counters"].get(counter) == value), None)

    def forwarding_after(n: int) -> bool:
        with lock:
            return any(not s["safe_hold"] for s in states[n:])

    try:
        policy.subscribe(policy.keys.state, "state", answer)
        watcher.subscribe(watcher.keys.plant_status, "plant_status", on_status)
        wait_for(lambda: states, 60.0, "a state")
        wait_for(lambda: (_resume_reply(policy) or {}).get("ok"), 60.0, "a resume", step=0.5)
        wait_for(lambda: forwarding_after(0), 60.0, "commands passing")
        for n_bad, (provocation, payload) in enumerate(
                (("malformed command", MALFORMED), ("NaN attractor", msgpack.packb(nan_attractor()))), start=1):
            code, counter = HANDLER_RULES[provocation]
            answering.clear()  # the bad command is the newest one (as the ROS 2 test's policy stops answering)
            with lock:
                n = len(states)
            wait_for(lambda: len(states) > n + 2, 60.0, "the states that go unanswered")
            with lock:
                n = len(states)
            policy.session.put(policy.keys.cmd_impedance, payload)
            held = wait_for(lambda: reason_after(code, n), 60.0, f"a {code} hold after the {provocation}")
            assert held["safe_hold"] and held["mode"] == "hold"
            wait_for(lambda: counted(counter, n_bad), 60.0, f"{counter} = {n_bad} in the plant's status")
            with lock:
                n = len(states)
            answering.set()
            wait_for(lambda: forwarding_after(n + 1), 60.0, f"the next valid command releasing the {provocation}")
        code, counter = HANDLER_RULES["policy stopped"]
        with lock:
            n = len(states)
        policy.close()  # its liveliness token goes
        policy_closed = True
        lost = wait_for(lambda: next((s for s in status[::-1] if s["hold_reason"].startswith(code)), None), 60.0,
                        "a policy_lost status")
        assert lost["safe_hold"] and lost["counters"][counter] == 1
        assert service.hold_policy.latched  # a returning policy does not resume it by itself
        assert not np.isnan(states[-1]["tcp_pos"]).any()
    finally:
        watcher.close()
        if not policy_closed:
            policy.close()
        close()


def test_the_simulator_started_hold_only_refuses_every_resume_as_real_arms_do():
    """``ilosa plant --hold-only`` (the simulator's) is the real arms' ``--hold-only``: held ``hold_only`` from the
    start, every resume refused naming the flag (the bare handler's test above, the ROS 2 bridge's
    ``test_a_push_during_hold_only_comes_back``, FCI's ``test_a_push_during_every_hold_comes_back_to_the_hold_pose``)."""
    mesh = Mesh(2)
    service, close = _sim_service(mesh, hold_only=True)
    tester = Node("policy", mesh.options(1), log)
    try:
        status: list[dict] = []
        tester.subscribe(tester.keys.plant_status, "plant_status", lambda _k, m: status.append(m))
        refused = wait_for(lambda: _resume_reply(tester), 60.0, "a reply to the resume", step=0.5)
        assert not refused.get("ok") and "--hold-only" in str(refused)
        st = wait_for(lambda: status[-1] if status else None, 60.0, "a status")
        assert st["safe_hold"] and reason_code(st["hold_reason"]) == "hold_only"
        assert service.arm.take(tick=False).resume is None
    finally:
        tester.close()
        close()
