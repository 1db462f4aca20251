"""The bridge as a real process between a fake ROS side and a policy, all on loopback.

Each test starts a :class:`FakeRos` (state CDR out, command samples recorded),
the bridge (``python -m services.ros2_bridge``) and an in-test policy (a Node
named ``policy`` that answers states with ``impedance`` commands).
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time

import msgpack
import numpy as np
import pytest

from services.keys import Keys
from services.ros2_bridge.profiles import load_profile
from services.ros2_bridge.ros_io import COMMAND_ROLES
from services.session import Node, SessionOptions

from tests.services.messages import HANDLER_RULES
from tests.services.procs import wait_alive

from .conftest import POS, Q, QUAT_WXYZ, ROOT, FakeRos, Proc, endpoint, wait_for

ATTRACTOR = POS + np.array([0.02, -0.01, 0.0])


class Policy:
    """A minimal policy: records states and plant_status; sends the command ``make(state)`` for each state."""

    def __init__(self, opts: SessionOptions) -> None:
        self.node = Node("policy", opts)
        keys = self.node.keys
        self.keys = keys
        self.states: list[dict] = []
        self.status: list[dict] = []
        self.make = None
        self._lock = threading.Lock()
        self.cmd = self.node.sender(keys.cmd_impedance, "impedance")
        self.node.subscribe(keys.state, "state", self._on_state)
        self.node.subscribe(keys.plant_status, "plant_status", self._on_status)

    def start(self, make) -> None:
        """Resume the plant (it starts in hold), then answer every state with ``make(state)``.

        The bridge may still be starting (its queryable not there yet): the request is retried, bounded.
        """
        def resumed():
            try:
                return self.node.request(self.keys.plant_ctl("resume"), timeout=10.0).get("ok")
            except ConnectionError:
                return False
        wait_for(resumed, 60.0, "the bridge answering plant/ctl/resume", step=0.5)
        self.make = make

    def _on_state(self, key, msg) -> None:
        with self._lock:
            self.states.append(msg)
            make = self.make
        if make is not None:
            cmd = make(msg)
            if cmd is not None:
                self.cmd.send(cmd)

    def _on_status(self, key, msg) -> None:
        with self._lock:
            self.status.append(msg)

    def reason_seen(self, code: str, since_index: int = 0):
        with self._lock:
            return next((s for s in self.status[since_index:] if s["hold_reason"].startswith(code)), None)


def impedance(state: dict, attractor=ATTRACTOR, stiffness=(600.0, 600.0, 600.0), mode="impedance") -> dict:
    return {"t": state["t"], "state_seq": state["seq"], "mode": mode, "attractor": np.asarray(attractor),
            "attractor_quat": None, "stiffness": np.asarray(stiffness), "nullspace_q": Q + 0.1,
            "nullspace_stiffness": 5.0}


@contextlib.contextmanager
def rig(ports, profile="human_friendly", extra=(), policy=True, publishing=True):
    prof = load_profile(profile)
    fake = FakeRos(prof, ports[0], publishing=publishing)
    bridge = Proc(["-m", "services.ros2_bridge", "--insecure-loopback", "--profile", profile, "--listen", endpoint(ports[1]),
                   "--connect", endpoint(ports[0]), "--max-state-age", "0.1", *extra])
    client = None
    try:
        if policy:
            client = Policy(SessionOptions(listen=(endpoint(ports[2]),),
                                           connect=(endpoint(ports[1]), endpoint(ports[0]))))
        yield fake, bridge, client
    finally:
        if client is not None:
            client.node.close()
        rc = bridge.stop()
        fake.close()
        assert rc in (0, -15), "\n".join(bridge.err[-20:])


def pose_of(msg) -> np.ndarray:
    p = msg.pose.position
    return np.array([p.x, p.y, p.z])


def test_state_flows_up_and_commands_arrive_as_controller_messages(ports):
    with rig(ports) as (fake, bridge, pol):
        st = wait_for(lambda: pol.states[-1] if pol.states else None, 60.0, "a state from the bridge")
        np.testing.assert_allclose(st["tcp_pos"], POS)
        np.testing.assert_allclose(st["tcp_quat"], QUAT_WXYZ)
        np.testing.assert_allclose(st["q"], Q)
        np.testing.assert_allclose(st["f_ext"], [1.0, 2.0, 3.0])
        assert st["scene"] == "real" and st["clock"] == "realtime" and st["task"] == {}
        # before a resume: a compliant hold at the measured pose, and the status says why
        wait_for(lambda: pol.reason_seen("not_resumed"), 5.0, "a not_resumed status")
        # the hold ramps up from nothing (the rate limits) to the hold stiffness and the profile's rotational
        wait_for(lambda: any(np.allclose(m.data, [50, 50, 50, 30, 30, 30, 0]) for m in fake.messages(
            "command.stiffness")), 5.0, "the hold stiffness")
        first = fake.messages("command.stiffness")[0]
        assert np.all(first.data[:3] <= 40.0 + 1e-6) and np.all(first.data[3:6] <= 1.0 + 1e-6)
        np.testing.assert_allclose(pose_of(fake.messages("command.equilibrium_pose")[-1]), POS)

        pol.start(impedance)
        t0 = time.monotonic()
        wait_for(lambda: any(np.allclose(pose_of(m), ATTRACTOR) for m in fake.messages("command.equilibrium_pose",
                                                                                       t0)),
                 5.0, "the commanded attractor on /equilibrium_pose")
        # stiffness ramps up (rate limit) to the commanded value, encoded in the controller's layout
        wait_for(lambda: any(np.allclose(m.data, [600, 600, 600, 30, 30, 30, 5]) for m in
                             fake.messages("command.stiffness", t0)), 5.0, "the commanded stiffness")
        ns = wait_for(lambda: fake.messages("command.nullspace", t0), 5.0, "a null-space target")[-1]
        assert ns.data.dtype == np.float32
        np.testing.assert_allclose(ns.data, Q + 0.1, rtol=1e-6)
        last = fake.messages("command.equilibrium_pose", t0)[-1]
        o = last.pose.orientation
        np.testing.assert_allclose([o.w, o.x, o.y, o.z], QUAT_WXYZ)   # attractor_quat None: measured orientation
        assert last.header.frame_id == "panda_link0"
        assert abs(last.header.stamp.sec - time.time()) < 5.0
        st = wait_for(lambda: pol.states[-1] if not pol.states[-1]["safe_hold"] else None, 5.0, "a forwarding state")
        assert st["mode"] == "impedance"


def test_attractor_jump_is_never_forwarded(ports):
    jump = POS + np.array([0.0, 0.3, 0.0])
    with rig(ports) as (fake, bridge, pol):
        wait_for(lambda: pol.states, 60.0, "a state")
        pol.start(lambda s: impedance(s, attractor=jump))
        wait_for(lambda: pol.reason_seen("attractor_jump"), 5.0, "an attractor_jump status")
        time.sleep(0.2)
        poses = [pose_of(m) for m in fake.messages("command.equilibrium_pose")]
        assert poses and all(np.linalg.norm(p - POS) < 1e-9 for p in poses)  # only holds at the measured pose
        assert all(np.all(m.data[:3] <= 50.0) for m in fake.messages("command.stiffness"))


def test_non_finite_command_gives_a_hold(ports):
    with rig(ports) as (fake, bridge, pol):
        st = wait_for(lambda: pol.states[-1] if pol.states else None, 60.0, "a state")
        pol.start(impedance)
        wait_for(lambda: pol.status and not pol.status[-1]["safe_hold"], 5.0, "forwarding")
        pol.make = None
        bad = {"v": 1, "seq": 0, "t": st["t"], "state_seq": st["seq"], "mode": "impedance",
               "attractor": [float("nan"), 0.0, 0.5], "attractor_quat": None, "stiffness": [600.0] * 3,
               "nullspace_q": None, "nullspace_stiffness": 0.0}
        n = len(pol.status)
        t0 = time.monotonic()
        for _ in range(20):  # a stream of bad commands, as a broken policy would send
            pol.node.session.put(pol.keys.cmd_impedance, msgpack.packb(bad))
            time.sleep(0.01)
        code, counter = HANDLER_RULES["NaN attractor"]  # as on the simulator (tests/services/test_plant_arm.py)
        s = wait_for(lambda: pol.reason_seen(code, n), 5.0, "a command_invalid status")
        assert s["safe_hold"] and s["counters"][counter] >= 1
        poses = [pose_of(m) for m in fake.messages("command.equilibrium_pose", t0 + 0.05)]
        assert poses and all(np.all(np.isfinite(p)) for p in poses)
        assert np.allclose(poses[-1], POS)


def test_stale_or_missing_state_forwards_no_command(ports):
    with rig(ports) as (fake, bridge, pol):
        wait_for(lambda: pol.states, 60.0, "a state")
        pol.start(impedance)
        wait_for(lambda: any(np.allclose(pose_of(m), ATTRACTOR) for m in fake.messages("command.equilibrium_pose")),
                 5.0, "forwarding")
        fake.publishing.clear()                      # the robot goes silent
        n = len(pol.status)
        s = wait_for(lambda: pol.reason_seen("state_stale", n), 5.0, "a state_stale status")
        assert s["safe_hold"]
        t0 = time.monotonic()
        time.sleep(0.3)
        poses = fake.messages("command.equilibrium_pose", t0)        # the last measured pose ...
        k = fake.messages("command.stiffness", t0)                    # ... with the hold stiffness, together
        assert poses and all(np.allclose(pose_of(m), POS) for m in poses)
        # one of each a tick; the bridge publishes with DROP congestion control (a realtime command is not queued
        # behind a late one), so on a busy machine one of either kind may be lost or late: 14 stiffness for 16 poses
        # once in a full-suite run at load ~10
        assert k and all(np.allclose(m.data[:3], 50.0) for m in k)
        assert abs(len(k) - len(poses)) <= max(2, len(poses) // 5), (len(k), len(poses))
        n_states = len(pol.states)
        time.sleep(0.1)
        assert len(pol.states) == n_states                           # no state is published from stale data


def test_missing_state_from_the_start(ports):
    with rig(ports, publishing=False) as (fake, bridge, pol):
        pol.start(impedance)
        s = wait_for(lambda: pol.reason_seen("no_state"), 60.0, "a no_state status")
        assert s["safe_hold"]
        wait_for(lambda: len([m for m in pol.status if m["hold_reason"].startswith("no_state")]) >= 3, 5.0,
                 "three no_state statuses (0.2 s of ticks)")
        assert fake.count() == 0                     # nothing at all: never a stiffness without a pose
        assert pol.states == []


def test_dry_run_prints_ros_messages_and_publishes_none(ports):
    with rig(ports, extra=("--dry-run",)) as (fake, bridge, pol):
        wait_for(lambda: pol.states, 60.0, "a state")
        pol.start(impedance)
        line = wait_for(lambda: next((json.loads(l) for l in list(bridge.lines) if '"/equilibrium_pose"' in l and
                                      np.allclose([json.loads(l)["message"]["pose"]["position"][k]
                                                   for k in "xyz"], ATTRACTOR)), None),
                        5.0, "a printed equilibrium pose")
        assert line["type"] == "geometry_msgs/msg/PoseStamped" and line["key"] == "equilibrium_pose"
        assert line["message"]["header"]["frame_id"] == "panda_link0"
        kinds = {json.loads(l)["topic"] for l in list(bridge.lines)}
        assert kinds == {"/equilibrium_pose", "/stiffness", "/equilibrium_configuration"}
        assert fake.count() == 0                      # nothing reached the ROS keys


def test_franka_ros2_profile_without_stiffness_topic(ports):
    with rig(ports, profile="franka_ros2_cartesian_impedance") as (fake, bridge, pol):
        wait_for(lambda: pol.states, 60.0, "a state")
        pol.start(impedance)
        wait_for(lambda: any(np.allclose(pose_of(m), ATTRACTOR) for m in fake.messages("command.equilibrium_pose")),
                 5.0, "the attractor on the example controller's equilibrium_pose")
        assert {r for r, *_ in fake.received} == {"command.equilibrium_pose"}


def _policy_server_runs() -> str:
    if not (ROOT / "services" / "policy" / "server.py").exists():
        return "services/policy/server.py does not exist yet"
    r = subprocess.run([sys.executable, "-c", "import services.policy.server"], cwd=ROOT, capture_output=True,
                       text=True, timeout=30)
    return "" if r.returncode == 0 else f"services.policy.server does not import: {r.stderr.strip()[-200:]}"


def test_the_real_policy_server_drives_the_bridge(ports):
    why = _policy_server_runs()
    if why:
        pytest.skip(why)
    with rig(ports, policy=False) as (fake, bridge, _):
        server = Proc(["-m", "services.policy.server", "--listen", endpoint(ports[3]),
                       "--connect", endpoint(ports[1]), "--connect", endpoint(ports[0])])
        try:
            opts = SessionOptions(listen=(endpoint(ports[2]),), connect=(endpoint(ports[1]),))
            with Node("watcher", opts) as node:
                status: list[dict] = []
                node.subscribe(Keys().plant_status, "plant_status", lambda k, m: status.append(m))
                # idle policy: it has not resumed the bridge, which holds at the measured pose
                wait_for(lambda: any(s["hold_reason"].startswith("not_resumed") for s in status), 60.0,
                         "the bridge holding before the policy server resumes it")
                wait_alive(node, ["policy"])  # the server's control verbs answer once its token is up
                reply = node.request(Keys().policy_ctl("record"), {}, timeout=30.0)
                assert reply.get("ok"), reply
                t0 = time.monotonic()
                # recording: kinesthetic -> zero stiffness in the controller's layout, pose at the measured pose
                wait_for(lambda: any(np.allclose(m.data, 0.0) for m in fake.messages("command.stiffness", t0)),
                         60.0, "kinesthetic zero stiffness on /stiffness")
                assert np.allclose(pose_of(fake.messages("command.equilibrium_pose", t0)[-1]), POS)
        finally:
            rc = server.stop()
            assert rc in (0, -15), "\n".join(server.err[-20:])


def test_rmw_zenoh_keys_and_attachment(ports, tmp_path):
    raw = json.loads((ROOT / "services/ros2_bridge/profiles/human_friendly.json").read_text())
    raw.update(name="rmw_test", key_format="rmw_zenoh", domain_id=7)
    for group in ("state", "command"):
        for spec in raw[group].values():
            spec["type_hash"] = "RIHS01_" + "0123456789abcdef" * 4
    path = tmp_path / "rmw_test.json"
    path.write_text(json.dumps(raw))
    prof = load_profile(str(path))
    assert prof.key("command.stiffness") == \
        "7/stiffness/std_msgs::msg::dds_::Float32MultiArray_/RIHS01_" + "0123456789abcdef" * 4
    with rig(ports, profile=str(path)) as (fake, bridge, pol):
        wait_for(lambda: pol.states, 60.0, "a state over rmw_zenoh keys")
        # until every role has arrived: a fresh-clone CI run once had six samples and no null-space target among
        # them (cause not found; 20 reruns at load 4 passed). If one is still missing, the assertion on the roles
        # below fails with each role's first seq numbers
        with contextlib.suppress(AssertionError):
            wait_for(lambda: {r for r, *_ in list(fake.received)} >= set(COMMAND_ROLES), 5.0, "every role")
        wait_for(lambda: len(fake.received) >= 6, 5.0, "command samples")
        with fake._lock:
            samples = list(fake.received)
        seqs: dict[str, list[int]] = {}
        gids: dict[str, set[bytes]] = {}
        for role, _, payload, att in samples:
            assert att is not None and len(att) == 33 and att[16] == 16
            seqs.setdefault(role, []).append(int.from_bytes(att[:8], "little", signed=True))
            gids.setdefault(role, set()).add(att[17:])
            ts = int.from_bytes(att[8:16], "little", signed=True)
            assert abs(ts / 1e9 - time.time()) < 5.0
        assert set(seqs) == {"command.equilibrium_pose", "command.stiffness", "command.nullspace"}, \
            {role: s[:8] for role, s in seqs.items()}
        for role, s in seqs.items():                                  # per publisher: 1, 2, 3, ...
            assert s[0] == 1 and all(b > a for a, b in zip(s, s[1:])) and s[-1] - s[0] < 2 * len(s), (role, s)
        assert all(len(g) == 1 for g in gids.values())                # one GID per publisher ...
        assert len(set.union(*gids.values())) == 3                    # ... and a different one for each


def test_policy_leaving_gives_a_hold(ports):
    with rig(ports) as (fake, bridge, pol):
        wait_for(lambda: pol.states, 60.0, "a state")
        pol.start(impedance)
        wait_for(lambda: pol.status and not pol.status[-1]["safe_hold"], 5.0, "forwarding")
        watcher = Node("watcher", SessionOptions(listen=(endpoint(ports[3]),), connect=(endpoint(ports[1]),)))
        try:
            seen: list[dict] = []
            watcher.subscribe(Keys().plant_status, "plant_status", lambda k, m: seen.append(m))
            time.sleep(0.3)
            pol.node.close()                          # the policy's liveliness token goes away
            code, counter = HANDLER_RULES["policy stopped"]  # as on the simulator (tests/services/test_plant_arm.py)
            s = wait_for(lambda: next((m for m in seen if m["hold_reason"].startswith(code)), None),
                         5.0, "a hold after the policy left")
            assert s["safe_hold"] and s["counters"][counter] == 1
        finally:
            watcher.close()


def test_the_real_policy_server_executing_reaches_the_controller(ports, tmp_path):
    """An executing policy's attractor and stiffness at the measured pose arrive as the controller's messages."""
    from ilosa import Policy

    t = np.linspace(0.0, 1.0, 30)[:, None]
    demo = POS + np.array([0.0, 0.0, 0.06]) * t  # a short lift from the robot's pose
    model = tmp_path / "lift.npz"
    Policy.from_demonstrations([np.vstack([demo, np.repeat(demo[-1:], 5, 0)])], train=False).save(model)
    expected = Policy.load(model).query(POS)
    with rig(ports, policy=False) as (fake, bridge, _):
        server = Proc(["-m", "services.policy.server", "--load", str(model), "--execute",
                       "--listen", endpoint(ports[3]), "--connect", endpoint(ports[1]), "--connect", endpoint(ports[0])])
        try:
            def converged():
                poses = fake.messages("command.equilibrium_pose")
                stiff = fake.messages("command.stiffness")
                return (poses and stiff and np.allclose(pose_of(poses[-1]), expected.attractor, atol=1e-6)
                        and np.allclose(np.asarray(stiff[-1].data[:3]), expected.stiffness, rtol=1e-5))
            wait_for(converged, 60.0, "the executing policy's attractor and stiffness on the controller topics")
            assert np.linalg.norm(expected.attractor - POS) > 1e-3  # the policy really moves the attractor
        finally:
            rc = server.stop()
            assert rc in (0, -15), "\n".join(server.err[-20:])


def test_a_robot_error_enters_hold_with_the_reason_until_it_is_gone_and_resumed(ports, tmp_path):
    """franka_ros2's robot_state reports a reflex: plant_fault: robot_error with the error's name in
    plant/status and events/plant, a hold at the measured pose; after the error, a resume moves it again."""
    raw = json.loads((ROOT / "services/ros2_bridge/profiles/human_friendly.json").read_text())
    raw["name"] = "hf_with_robot_state"
    raw["state"]["robot_state"] = {"topic": "/franka_robot_state_broadcaster/robot_state",
                                   "type": "franka_msgs/msg/FrankaRobotState"}
    path = tmp_path / "hf_rs.json"
    path.write_text(json.dumps(raw))
    with rig(ports, profile=str(path)) as (fake, bridge, pol):
        events: list[dict] = []
        pol.node.subscribe(pol.keys.events("plant"), "event", lambda k, m: events.append(m))
        wait_for(lambda: pol.states, 60.0, "a state")
        pol.start(impedance)
        wait_for(lambda: any(np.allclose(pose_of(m), ATTRACTOR) for m in fake.messages("command.equilibrium_pose")),
                 5.0, "forwarding while the robot is in mode move")
        n = len(pol.status)
        fake.robot_errors = {"cartesian_reflex"}
        fake.robot_mode = 4                                            # ROBOT_MODE_REFLEX
        s = wait_for(lambda: pol.reason_seen("plant_fault", n), 5.0, "a plant_fault status")
        assert s["safe_hold"] and "robot_error: robot_mode reflex; current_errors: cartesian_reflex" in \
            s["hold_reason"]
        ev = wait_for(lambda: next((e for e in events if e["name"] == "safe_hold_entered"
                                    and "cartesian_reflex" in e["detail"]["reason"]), None), 5.0, "the event")
        assert ev["detail"]["reason"].startswith("plant_fault: robot_error")
        t0 = time.monotonic()
        time.sleep(0.2)
        poses = fake.messages("command.equilibrium_pose", t0)
        assert poses and all(np.allclose(pose_of(m), POS) for m in poses)   # held at the measured pose
        refused = pol.node.request(pol.keys.plant_ctl("resume"), timeout=10.0)  # a resume during the error ...
        assert not refused.get("ok") and "cartesian_reflex" in json.dumps(refused), refused
        time.sleep(0.2)
        assert all(np.allclose(pose_of(m), POS) for m in fake.messages("command.equilibrium_pose", t0))  # ... is void
        fake.robot_errors, fake.robot_mode = set(), 2                   # the error is gone ...
        time.sleep(0.3)
        assert pol.status[-1]["hold_reason"].startswith("plant_fault")  # ... still held: it was latched
        reply = pol.node.request(pol.keys.plant_ctl("resume"), timeout=10.0)
        assert reply.get("ok"), reply
        t1 = time.monotonic()
        wait_for(lambda: any(np.allclose(pose_of(m), ATTRACTOR) for m in fake.messages("command.equilibrium_pose",
                                                                                       t1)),
                 5.0, "forwarding again after the resume")
