"""The wildcard key expressions of services.keys (every robot's keys, every verb of a control), judged by Zenoh's
own key-expression algebra (``zenoh.KeyExpr.includes``): each includes exactly the concrete keys it names, for
any robot, and nothing of another key. The access-control lists (services.identity) and the fleet monitor are
built from them."""

import pytest
import zenoh

from ilosa.errors import ConfigError
from services.keys import EVERY_KEY, LOCKSTEP_ROLES, LOGGER_VERBS, PLANT_VERBS, POLICY_VERBS, SIM_VERBS, Keys


def _includes(wild: str, key: str) -> bool:
    return zenoh.KeyExpr(wild).includes(zenoh.KeyExpr(key))


def _concrete(k: Keys) -> list[str]:
    """Every concrete key of robot ``k`` the contract names."""
    return [k.state, k.cmd_impedance, k.teleop_feedback, k.teleop_buttons, k.teleop_status, k.sim_hand,
            k.policy_status, k.plant_status, k.metrics, k.events("plant"), k.alive("policy"),
            *(k.lockstep(r) for r in LOCKSTEP_ROLES), *(k.policy_ctl(v) for v in POLICY_VERBS),
            *(k.plant_ctl(v) for v in PLANT_VERBS), *(k.sim_ctl(v) for v in SIM_VERBS),
            *(k.logger_ctl(v) for v in LOGGER_VERBS)]


def test_every_robots_keys_include_exactly_the_same_key_of_each_robot():
    every = Keys.any_robot()
    for robot in ("panda", "fr3_left"):
        k = Keys(robot)
        keys = _concrete(k)
        for wild, key in zip(_concrete(every), keys):
            assert [other for other in keys if _includes(wild, other)] == [key], wild
            assert Keys.robot_of(key) == robot
        assert all(_includes(EVERY_KEY, key) for key in keys)


def test_each_wildcard_includes_its_family_and_nothing_else():
    every, k = Keys.any_robot(), Keys("panda")
    families = {every.teleop_all: [k.teleop_feedback, k.teleop_buttons, k.teleop_status],
                every.policy_ctl_all: [k.policy_ctl(v) for v in POLICY_VERBS],
                every.plant_ctl_all: [k.plant_ctl(v) for v in PLANT_VERBS],
                every.sim_ctl_all: [k.sim_ctl(v) for v in SIM_VERBS],
                every.logger_ctl_all: [k.logger_ctl(v) for v in LOGGER_VERBS]}
    for wild, family in families.items():
        assert [key for key in _concrete(k) if _includes(wild, key)] == family, wild


def test_a_robot_id_that_is_not_one_chunk_is_refused_and_no_robot_is_named_any():
    for bad in ("*", "**", "a/b", ""):
        with pytest.raises(ConfigError, match="one key chunk"):
            Keys(bad)
