"""The crisp profile: set_parameters over Zenoh and the bridge driving a fake CRISP controller.

The oracle is third-party code (see :mod:`.crisp_fake`): zenoh-ros-type's message classes
and SetParameters classes on pycdr2 transcribed from rcl_interfaces, with CRISP's own topic,
service and parameter names. The rate limit, deadband and timeout are checked on an injected
clock (counts, not wall time); the process tests run the bridge as a real process on loopback.
"""

from __future__ import annotations

import contextlib
import json
import time
import threading

import numpy as np
import pytest

from services.keys import Keys
from services.ros2_bridge import parameters as P
from services.ros2_bridge.cdr import CdrError
from services.ros2_bridge.profiles import load_profile, parse_profile
from services.session import Node, SessionOptions, open_session

from .conftest import POS, Q, QUAT_WXYZ, ROOT, Proc, endpoint, wait_for
from .crisp_fake import (JOINTS, PARAMETER_DOUBLE, SERVICE_KEY, STIFFNESS_PARAMETERS, FakeCrisp,
                         SetParametersRequest, SetParametersResponse, SetParametersResult)
from .test_bridge_process import Policy, impedance

ATTRACTOR = POS + np.array([0.02, -0.01, 0.0])
HOLD = {"task.k_pos_x": 50.0, "task.k_pos_y": 50.0, "task.k_pos_z": 50.0, "task.k_rot_x": 30.0,
        "task.k_rot_y": 30.0, "task.k_rot_z": 30.0, "nullspace.stiffness": 0.0}


# -- CDR against the third-party classes ---------------------------------------------------------
def test_request_decodes_as_set_parameters_with_a_third_party_decoder():
    req = SetParametersRequest.deserialize(P.encode_request([("task.k_pos_x", 312.5), ("nullspace.stiffness", 0.0)]))
    assert [(p.name, p.value.type, p.value.double_value) for p in req.parameters] == \
        [("task.k_pos_x", PARAMETER_DOUBLE, 312.5), ("nullspace.stiffness", PARAMETER_DOUBLE, 0.0)]
    v = req.parameters[0].value
    assert (v.bool_value, v.integer_value, v.string_value) == (False, 0, "")
    assert [v.byte_array_value, v.bool_array_value, v.integer_array_value, v.double_array_value,
            v.string_array_value] == [[]] * 5
    with pytest.raises(CdrError, match="not finite"):
        P.encode_request([("task.k_pos_x", float("nan"))])


def test_third_party_responses_are_understood_and_garbage_is_not():
    payload = SetParametersResponse(results=[SetParametersResult(successful=True, reason=""),
                                             SetParametersResult(successful=False, reason="out of bounds")]).serialize()
    assert P.decode_response(payload) == [(True, ""), (False, "out of bounds")]
    for bad in (b"", b"\x07not cdr", payload[:10]):
        with pytest.raises(CdrError):
            P.decode_response(bad)


def test_deadband_and_zero_crossings():
    old = {"a": 100.0, "b": 0.0}
    assert not P.changed({"a": 101.0, "b": 0.0}, old, 0.02)
    assert P.changed({"a": 103.0, "b": 0.0}, old, 0.02)
    assert P.changed({"a": 100.0, "b": 1e-3}, old, 0.02)     # leaving zero always counts
    assert P.changed({"a": 0.0, "b": 0.0}, {"a": 1e-3, "b": 0.0}, 0.5)  # reaching zero too
    assert P.changed(old, None, 0.02)


# -- the setter against a fake controller's queryable, on an injected clock ----------------------
@contextlib.contextmanager
def setter_rig(ports, answer):
    fake = FakeCrisp(ports[0], POS, QUAT_WXYZ, Q, answer=answer)
    session = open_session(SessionOptions(connect=(endpoint(ports[0]),)))
    seen = threading.Event()
    sub = session.declare_subscriber("current_pose", lambda sample: seen.set())
    try:
        # a state sample proves the link is up; the fake declared its queryable before it published
        wait_for(seen.is_set, 10.0, "a sample from the fake robot")
        yield fake, P.ParameterSetter(session, load_profile("crisp"))
    finally:
        sub.undeclare()
        session.close()
        fake.close()


def slots(k: float, rot: float = 30.0, ns: float = 0.0) -> dict[str, float]:
    return {"kx": k, "ky": k, "kz": k, "krx": rot, "kry": rot, "krz": rot, "k_nullspace": ns}


def test_setter_is_rate_limited_one_call_at_a_time_and_skips_small_changes(ports):
    with setter_rig(ports, "ok") as (fake, setter):
        assert setter.offer(slots(200.0), 0.0)
        wait_for(lambda: setter.applied, 5.0, "the first reply")
        assert fake.held()["task.k_pos_x"] == 200.0 and setter.poll(0.0) == []
        assert not setter.offer(slots(400.0), 0.05)      # 20 Hz would be too fast for a 10 Hz limit
        assert not setter.offer(slots(201.0), 0.2)       # within the 2 % deadband: no call
        assert setter.offer(slots(400.0), 0.2)
        assert not setter.offer(slots(0.0), 0.35)        # the previous call may still be in flight ...
        wait_for(lambda: (setter.applied or {}).get("task.k_pos_x") == 400.0, 5.0, "the second reply")
        assert setter.offer(slots(0.0, rot=0.0), 0.4)    # ... and once answered, kinesthetic goes out
        wait_for(lambda: setter.counters().get("param_ok") == 3, 5.0, "the third reply")
        assert fake.held() == {n: 0.0 for n in STIFFNESS_PARAMETERS}
        assert len(fake.calls()) == 3 and fake.decode_errors == 0
        assert all(ty == PARAMETER_DOUBLE for call in fake.calls() for ty, _ in call.values())
        assert setter.counters() == {"param_calls": 3, "param_ok": 3}


@pytest.mark.parametrize("answer, kind", [("reject", "rejected"), ("garbage", "undecodable"),
                                          ("silent", "timeout"), ("absent", "no_answer")])
def test_setter_reports_what_did_not_take_effect(ports, answer, kind):
    with setter_rig(ports, answer) as (fake, setter):
        assert setter.offer(slots(200.0), 0.0)
        if answer != "absent":
            wait_for(lambda: fake.calls(), 10.0, "the request at the controller")
        if kind == "timeout":
            assert setter.poll(0.45) == []               # within timeout_s = 0.5 s of the bridge's clock
            faults = setter.poll(0.55)
        else:
            faults = wait_for(lambda: setter.poll(0.0), 10.0, f"a {kind} fault")
        assert [f.kind for f in faults] == [kind]
        assert faults[0].values == tuple((n, v) for n, v in zip(STIFFNESS_PARAMETERS, [200.0] * 3 + [30.0] * 3 +
                                                                   [0.0]))
        if kind == "rejected":
            assert "task.k_pos_x=200: Parameter 'task.k_pos_x' rejected by the test" in faults[0].detail
        assert setter.applied is None and setter.counters()[f"param_{kind}"] == 1
        assert setter.offer(slots(200.0), 0.7)          # nothing applied: the same values are tried again


# -- the bridge as a process against the fake CRISP robot ------------------------------------------
class Events:
    """Records ``events/plant``."""

    def __init__(self, node: Node) -> None:
        self.seen: list[dict] = []
        self._lock = threading.Lock()
        node.subscribe(Keys().events("plant"), "event", self._on)

    def _on(self, key, msg) -> None:
        with self._lock:
            self.seen.append(msg)

    def named(self, name: str) -> list[dict]:
        with self._lock:
            return [e for e in self.seen if e["name"] == name]


@contextlib.contextmanager
def crisp_rig(ports, answer="ok", profile="crisp"):
    """The fake robot, the bridge and a policy; the robot's state starts once the bridge's plant_status
    reaches the policy, so that the policy's subscribers (events included) see what follows."""
    fake = FakeCrisp(ports[0], POS, QUAT_WXYZ, Q, answer=answer, publishing=False)
    # staleness is not what these tests are about: a loaded machine must not turn them into state_stale holds
    bridge = Proc(["-m", "services.ros2_bridge", "--insecure-loopback", "--profile", profile, "--listen", endpoint(ports[1]),
                   "--connect", endpoint(ports[0]), "--max-state-age", "0.5"])
    pol = Policy(SessionOptions(listen=(endpoint(ports[2]),), connect=(endpoint(ports[1]), endpoint(ports[0]))))
    events = Events(pol.node)
    try:
        wait_for(lambda: pol.status, 30.0, "the bridge's plant_status")
        fake.publishing.set()
        yield fake, bridge, pol, events
    finally:
        pol.node.close()
        rc = bridge.stop(timeout=15.0)   # a loaded machine may take seconds to close the sessions
        fake.close()
        assert rc in (0, -15), "\n".join(bridge.err[-20:])


def near(a, b, tol=1e-9) -> bool:
    return bool(np.allclose(a, b, atol=tol))


def patient_profile(tmp_path) -> str:
    """The crisp profile with a 5 s reply timeout: a loaded machine must not turn a slow reply into a timeout."""
    raw = json.loads((ROOT / "services/ros2_bridge/profiles/crisp.json").read_text())
    raw["parameters"]["timeout_s"] = 5.0
    path = tmp_path / "crisp_patient.json"
    path.write_text(json.dumps(raw))
    return str(path)


def test_crisp_profile_drives_the_controller_pose_and_stiffness(ports, tmp_path):
    with crisp_rig(ports, profile=patient_profile(tmp_path)) as (fake, bridge, pol, events):
        # before a resume: the target is the measured pose and the controller is set to the hold stiffness
        wait_for(lambda: pol.reason_seen("not_resumed"), 20.0, "a not_resumed status")
        wait_for(lambda: fake.held() == HOLD, 30.0, "the hold stiffness at the controller")
        assert near(fake.target_positions()[-1], POS)
        moved = POS + np.array([0.01, 0.0, -0.005])
        t_moved = time.monotonic()
        fake.move_to(moved)  # the arm pushed away in the hold: the target stays at the hold's pose (latched)
        wait_for(lambda: len(fake.target_positions(since=t_moved + 0.2)) >= 10, 10.0, "targets after the push")
        assert all(near(p, POS) for p in fake.target_positions(since=t_moved)), "the hold followed the arm"

        pol.start(lambda st: impedance(st, attractor=np.asarray(st["tcp_pos"]) + [0.02, -0.01, 0.0]))
        want = {**HOLD, "task.k_pos_x": 600.0, "task.k_pos_y": 600.0, "task.k_pos_z": 600.0,
                "nullspace.stiffness": 5.0}
        wait_for(lambda: fake.held() == want, 30.0, "the commanded stiffness at the controller")
        wait_for(lambda: any(near(p, moved + [0.02, -0.01, 0.0]) for p in fake.target_positions()), 5.0,
                 "the attractor on target_pose")
        jt = wait_for(lambda: fake.joint_targets[-1] if fake.joint_targets else None, 5.0, "a target_joint")
        assert list(jt.name) == JOINTS
        np.testing.assert_allclose(jt.position, Q + 0.1)

        pol.make = lambda st: impedance(st, mode="kinesthetic")
        wait_for(lambda: fake.held() == {n: 0.0 for n in STIFFNESS_PARAMETERS}, 30.0, "zero stiffness (kinesthetic)")
        calls = fake.calls()
        assert fake.decode_errors == 0 and not events.named("controller_parameters_failed")
        assert all(set(c) == set(STIFFNESS_PARAMETERS) for c in calls)
        assert all(ty == PARAMETER_DOUBLE for c in calls for ty, _ in c.values())
        counters = wait_for(lambda: pol.status[-1]["counters"] if pol.status else None, 5.0, "plant_status")
        assert counters["param_ok"] >= 3 and "param_rejected" not in counters


@pytest.mark.parametrize("answer, kind", [("reject", "rejected"), ("silent", "timeout")])
def test_stiffness_that_did_not_take_effect_holds_and_is_reported(ports, answer, kind, tmp_path):
    # a rejection is told apart from a timeout only if it arrives within the timeout (at load 20 it did not
    # within the shipped 0.5 s); the silent server is timed out under the shipped profile
    profile = patient_profile(tmp_path) if answer == "reject" else "crisp"
    with crisp_rig(ports, answer, profile=profile) as (fake, bridge, pol, events):
        ev = wait_for(lambda: events.named("controller_parameters_failed"), 20.0, "the fault event")[0]
        assert ev["detail"]["kind"] == kind
        assert ev["detail"]["service"] == "/cartesian_impedance_controller/set_parameters"
        st = wait_for(lambda: pol.reason_seen("plant_fault"), 5.0, "a plant_fault status")
        assert f"set_parameters {kind}" in st["hold_reason"] and st["safe_hold"]
        reply = pol.node.request(pol.keys.plant_ctl("resume"), timeout=10.0)
        assert not reply["ok"] and "stiffness is not set" in reply["error"]
        # the arm is held where it is: no command moves the target away from the measured pose
        pol.make = impedance
        counters = wait_for(lambda: pol.status[-1]["counters"] if pol.status and
                            pol.status[-1]["counters"].get(f"param_{kind}", 0) >= 2 else None, 10.0,
                            "a second failed call")
        assert counters.get("param_ok", 0) == 0
        assert all(near(p, POS) for p in fake.target_positions())
        assert fake.decode_errors == 0 and len(events.named("controller_parameters_failed")) == 1


def test_rmw_zenoh_service_call_carries_the_attachment_and_counts_from_one(ports):
    raw = json.loads((ROOT / "services/ros2_bridge/profiles/crisp.json").read_text())
    raw.update(name="crisp_rmw", key_format="rmw_zenoh", domain_id=3)
    for group in ("state", "command"):
        for spec in raw[group].values():
            if spec is not None:
                spec["type_hash"] = "RIHS01_" + "0123456789abcdef" * 4
    raw["parameters"]["type_hash"] = "RIHS01_" + "fedcba9876543210" * 4
    prof = parse_profile(raw)
    key = ("3/cartesian_impedance_controller/set_parameters/rcl_interfaces::srv::dds_::SetParameters_/RIHS01_"
           + "fedcba9876543210" * 4)
    assert prof.service_key() == key
    seen: list[tuple[bytes, list]] = []

    def serve(query) -> None:   # rmw_zenoh's server: CDR request in the payload, the client's ids attached
        req = SetParametersRequest.deserialize(query.payload.to_bytes())
        seen.append((query.attachment.to_bytes(), [p.name for p in req.parameters]))
        query.reply(query.key_expr, SetParametersResponse(
            results=[SetParametersResult(successful=True, reason="")] * len(req.parameters)).serialize())

    server = open_session(SessionOptions(listen=(endpoint(ports[0]),)))
    qable = server.declare_queryable(key, serve)
    client = open_session(SessionOptions(connect=(endpoint(ports[0]),)))
    linked = threading.Event()
    ping = client.declare_subscriber("ping", lambda sample: linked.set())
    try:
        wait_for(lambda: server.put("ping", b"") or linked.is_set(), 10.0, "the link to the server", step=0.05)
        setter = P.ParameterSetter(client, prof)
        for i, now in enumerate((0.0, 0.2)):
            assert setter.offer(slots(100.0 * (i + 1)), now)
            wait_for(lambda: (setter.applied or {}).get("task.k_pos_x") == 100.0 * (i + 1), 10.0, "its reply")
        assert setter.poll(0.2) == []
    finally:
        ping.undeclare()
        qable.undeclare()
        client.close()
        server.close()
    assert [names for _, names in seen] == [list(STIFFNESS_PARAMETERS)] * 2
    # rmw_zenoh AttachmentData: int64 sequence number, int64 source timestamp [ns], the 16-byte GID
    # serialised with its length (attachment_helpers.cpp); sequence numbers count from 1 per client
    for i, (att, _) in enumerate(seen):
        assert len(att) == 33 and att[16] == 16
        assert int.from_bytes(att[:8], "little", signed=True) == i + 1
        assert int.from_bytes(att[8:16], "little", signed=True) > 0
    assert seen[0][0][17:] == seen[1][0][17:]


def test_dry_run_prints_the_set_parameters_request_and_calls_nothing(ports):
    fake = FakeCrisp(ports[0], POS, QUAT_WXYZ, Q)
    bridge = Proc(["-m", "services.ros2_bridge", "--insecure-loopback", "--profile", "crisp", "--dry-run", "--listen", endpoint(ports[1]),
                   "--connect", endpoint(ports[0]), "--max-state-age", "0.1"])
    try:
        line = wait_for(lambda: next((json.loads(ln) for ln in list(bridge.lines) if '"service"' in ln), None), 20.0,
                        "a printed set_parameters request")
        assert line["service"] == "/cartesian_impedance_controller/set_parameters"
        assert line["key"] == SERVICE_KEY and line["type"] == "rcl_interfaces/srv/SetParameters"
        assert [p["name"] for p in line["request"]["parameters"]] == list(STIFFNESS_PARAMETERS)
        assert all(p["value"]["type"] == PARAMETER_DOUBLE for p in line["request"]["parameters"])
        wait_for(lambda: any('"/target_pose"' in ln for ln in list(bridge.lines)), 5.0, "a printed target pose")
        assert fake.calls() == [] and fake.target_positions() == []
    finally:
        rc = bridge.stop(timeout=15.0)
        fake.close()
    assert rc in (0, -15), "\n".join(bridge.err[-20:])
