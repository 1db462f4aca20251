"""The gripper over ROS 2: a profile's ``gripper`` section and the bridge driving a fake franka_gripper.

The oracle is third-party code (:mod:`.gripper_fake`): zenoh-ros-type's action plumbing and rosbags fed the
upstream .action texts in a store of its own. The process tests run the bridge as a real process on loopback.
"""

from __future__ import annotations

import contextlib
import json

import pytest
from zenoh_ros_type.action import ActionResultRequest
from zenoh_ros_type.unique_identifier_msgs import UUID

from services.ros2_bridge import gripper as G
from services.ros2_bridge.profiles import ProfileError, load_profile, parse_profile
from services.session import SessionOptions

from .conftest import ROOT, FakeRos, Proc, endpoint, wait_for
from .gripper_fake import STORE, FakeGripper, _t
from .test_bridge_process import Policy, impedance

FRANKA = {"interface": "franka_gripper", "node": "/fr3_gripper", "joint_states": "/fr3_gripper/joint_states",
          "joints": ["fr3_finger_joint1", "fr3_finger_joint2"], "force": 30.0, "epsilon_inner": 0.004,
          "timeout_s": 5.0}
COMMAND = {"interface": "gripper_command", "action": "/fr3_gripper/gripper_action",
           "joint_states": "/fr3_gripper/joint_states", "max_effort": 25.0, "timeout_s": 5.0}


def profile_with(gripper, base="human_friendly", **extra):
    raw = json.loads((ROOT / f"services/ros2_bridge/profiles/{base}.json").read_text())
    return {**raw, "gripper": gripper, **extra}


# -- the profile's section and the goals' CDR against the third-party decoder -----------------------
def test_profile_gripper_section_is_validated():
    assert parse_profile(profile_with(None)).gripper is None
    spec = parse_profile(profile_with(FRANKA)).gripper
    assert spec.actions() == {"move": ("/fr3_gripper/move", "franka_msgs/action/Move"),
                              "grasp": ("/fr3_gripper/grasp", "franka_msgs/action/Grasp")}
    assert parse_profile(profile_with(COMMAND)).gripper.actions()["grasp"] == \
        ("/fr3_gripper/gripper_action", "control_msgs/action/GripperCommand")
    for bad, match in (({**FRANKA, "interface": "robotiq"}, "interface 'robotiq' unknown; valid: franka_gripper"),
                       ({**FRANKA, "speed": 0.2}, r"speed 0.2 must be a number in \(0, 0.05\]"),
                       ({**FRANKA, "action": "/x"}, "takes 'node', not 'action'"),
                       ({**FRANKA, "joints": ["a"]}, "two finger joint names"),
                       ({**FRANKA, "colour": 1}, "unknown fields")):
        with pytest.raises(ProfileError, match=match):
            parse_profile(profile_with(bad))
    with pytest.raises(ProfileError, match="only key_format 'ros2dds'"):
        raw = profile_with(FRANKA, key_format="rmw_zenoh")
        for group in ("state", "command"):
            for spec_ in raw[group].values():
                spec_["type_hash"] = "RIHS01_" + "0" * 64
        parse_profile(raw)


def _decode_goal(payload: bytes, action: str):
    return bytes(UUID.deserialize(payload[:20]).uuid), STORE.deserialize_cdr(payload[:4] + payload[20:],
                                                                             _t(action, "Goal"))


def test_goals_decode_with_the_upstream_definitions():
    spec = parse_profile(profile_with(FRANKA)).gripper
    gid = bytes(range(16))
    got_id, move = _decode_goal(G.encode_goal("franka_msgs/action/Move", gid, 0.07, spec), "franka_msgs/action/Move")
    assert got_id == gid and (move.width, move.speed) == (0.07, 0.05)
    _, grasp = _decode_goal(G.encode_goal("franka_msgs/action/Grasp", gid, 0.5, spec), "franka_msgs/action/Grasp")
    assert (grasp.width, grasp.speed, grasp.force) == (0.08, 0.05, 30.0)   # clipped into the stroke
    assert (grasp.epsilon.inner, grasp.epsilon.outer) == (0.004, 0.08)
    cspec = parse_profile(profile_with(COMMAND)).gripper
    _, cmd = _decode_goal(G.encode_goal("control_msgs/action/GripperCommand", gid, 0.03, cspec),
                          "control_msgs/action/GripperCommand")
    assert (cmd.command.position, cmd.command.max_effort) == (0.015, 25.0)  # franka_gripper: width = 2 position
    assert bytes(ActionResultRequest.deserialize(G.encode_result_request("franka_msgs/action/Move", gid))
                 .goal_id.uuid) == gid


# -- the bridge as a process against the fake gripper ---------------------------------------------------
@contextlib.contextmanager
def gripper_rig(ports, tmp_path, gripper, answer="ok"):
    path = tmp_path / "with_gripper.json"
    path.write_text(json.dumps(profile_with(gripper)))
    fake = FakeRos(load_profile(str(path)), ports[0])
    hand = FakeGripper(fake.session, answer=answer)
    bridge = Proc(["-m", "services.ros2_bridge", "--insecure-loopback", "--profile", str(path), "--listen",
                   endpoint(ports[1]), "--connect", endpoint(ports[0]), "--max-state-age", "0.5"])
    pol = Policy(SessionOptions(listen=(endpoint(ports[2]),), connect=(endpoint(ports[1]), endpoint(ports[0]))))
    try:
        yield hand, pol
    finally:
        pol.node.close()
        rc = bridge.stop(timeout=15.0)
        hand.close()
        fake.close()
        assert rc in (0, -15), "\n".join(bridge.err[-20:])


def with_hand(width, grasp):
    return lambda st: {**impedance(st), "gripper_width": width, "gripper_grasp": grasp}


def test_width_reaches_the_state_and_targets_reach_franka_gripper_as_grasp_and_move(ports, tmp_path):
    with gripper_rig(ports, tmp_path, FRANKA) as (hand, pol):
        st = wait_for(lambda: next((s for s in reversed(pol.states) if "gripper_width" in s), None), 30.0,
                      "a state with the gripper's width")
        assert st["gripper_width"] == pytest.approx(0.06, abs=1e-12)   # (0.031 + 0.029) m: the fingers summed
        pol.start(with_hand(0.02, True))
        action, goal = wait_for(lambda: hand.seen()[0] if hand.seen() else None, 30.0, "a goal at the gripper")
        assert action == "franka_msgs/action/Grasp"
        assert (goal.width, goal.speed, goal.force, goal.epsilon.inner) == (0.02, 0.05, 30.0, 0.004)
        wait_for(lambda: any(abs(s.get("gripper_width", 1) - 0.02) < 1e-9 for s in pol.states[-20:]), 30.0,
                 "the grasped width in the state")
        pol.make = with_hand(0.07, False)
        action, goal = wait_for(lambda: hand.seen()[1] if len(hand.seen()) > 1 else None, 30.0, "a second goal")
        assert action == "franka_msgs/action/Move" and (goal.width, goal.speed) == (0.07, 0.05)
        counters = wait_for(lambda: pol.status[-1]["counters"] if pol.status and
                            pol.status[-1]["counters"].get("gripper_ok", 0) >= 2 else None, 30.0, "two goals done")
        assert counters["gripper_goals"] == 2 and len(hand.seen()) == 2 and hand.result_requests == 2
        assert hand.decode_errors == 0 and not pol.status[-1]["safe_hold"]


@pytest.mark.parametrize("gripper, answer, counter, text", [
    (COMMAND, "reject", "gripper_rejected", "goal rejected"),
    (FRANKA, "error", "gripper_error", "status 6: libfranka: command failed")])
def test_a_rejected_or_failed_goal_holds_the_arm_and_is_counted(ports, tmp_path, gripper, answer, counter, text):
    with gripper_rig(ports, tmp_path, gripper, answer=answer) as (hand, pol):
        pol.start(with_hand(0.03, True))
        action, goal = wait_for(lambda: hand.seen()[0] if hand.seen() else None, 30.0, "a goal at the gripper")
        if gripper is COMMAND:
            assert action == "control_msgs/action/GripperCommand"
            assert (goal.command.position, goal.command.max_effort) == (0.015, 25.0)
        else:
            assert action == "franka_msgs/action/Grasp" and goal.width == 0.03
        st = wait_for(lambda: pol.reason_seen("plant_fault"), 30.0, "a plant_fault status")
        assert text in st["hold_reason"] and st["safe_hold"] and st["counters"][counter] == 1
        pol.make = with_hand(0.05, False)     # no more goals after a fault
        reply = pol.node.request(pol.keys.plant_ctl("resume"), timeout=10.0)
        assert not reply["ok"]
        assert len(hand.seen()) == 1 and hand.decode_errors == 0


def test_a_gripper_command_that_did_not_reach_its_width_is_counted_without_a_hold(ports, tmp_path):
    # GripperCommand's result has no error text: ABORTED with reached_goal false is a missed grasp, not a fault
    with gripper_rig(ports, tmp_path, COMMAND, answer="error") as (hand, pol):
        pol.start(with_hand(0.03, True))
        wait_for(lambda: hand.seen(), 30.0, "a goal at the gripper")
        counters = wait_for(lambda: pol.status[-1]["counters"] if pol.status and
                            pol.status[-1]["counters"].get("gripper_failed") else None, 30.0, "the failed goal")
        assert "gripper_error" not in counters
        pol.make = with_hand(0.05, False)     # the link goes on: the next target is sent
        _, goal = wait_for(lambda: hand.seen()[1] if len(hand.seen()) > 1 else None, 30.0, "a second goal")
        assert goal.command.position == 0.025
        assert not pol.reason_seen("plant_fault") and not pol.status[-1]["safe_hold"]
