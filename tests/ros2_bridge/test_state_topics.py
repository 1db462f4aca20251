"""State topics in a profile: their own publishing rate and the robot-state role."""

from __future__ import annotations

import json

import pytest

from services.ros2_bridge import profiles
from services.ros2_bridge.profiles import ProfileError, parse_profile


def raw_human_friendly() -> dict:
    res = profiles.resources.files("services.ros2_bridge").joinpath("profiles", "human_friendly.json")
    return json.loads(res.read_text())


def test_a_state_topic_may_give_its_rate_and_a_robot_state_topic():
    raw = raw_human_friendly()
    raw["state"]["joint_states"]["rate_hz"] = 30
    raw["state"]["robot_state"] = {"topic": "/franka_robot_state_broadcaster/robot_state",
                                   "type": "franka_msgs/msg/FrankaRobotState", "rate_hz": 1000.0}
    p = parse_profile(raw)
    assert p.spec("state.joint_states").rate_hz == 30.0
    assert p.spec("state.pose").rate_hz == 0.0                       # not given: judged by max_state_age alone
    assert p.key("state.robot_state") == "franka_robot_state_broadcaster/robot_state"


@pytest.mark.parametrize("group, role, value", [("state", "joint_states", 0.0), ("state", "pose", "30"),
                                                ("state", "pose", True), ("command", "equilibrium_pose", 100.0)])
def test_a_bad_rate_names_the_field(group, role, value):
    raw = raw_human_friendly()
    raw[group][role]["rate_hz"] = value
    with pytest.raises(ProfileError, match="rate_hz"):
        parse_profile(raw)
