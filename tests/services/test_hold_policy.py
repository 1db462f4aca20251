"""The shared hold policy: every rule of services.plant.hold, checked against its documented order."""

from __future__ import annotations

import math

import pytest

from ilosa.errors import ConfigError
from services.plant.hold import HOLD_REASONS, HoldConfig, HoldPolicy, HoldReason, reason_code

CFG = HoldConfig(command_timeout_s=0.05, max_state_age_s=0.02)


def resumed(cfg: HoldConfig = CFG, newest: int = 0) -> HoldPolicy:
    p = HoldPolicy(cfg)
    p.resume(newest)
    return p


def test_a_new_plant_holds_until_a_resume_and_then_a_fresh_command():
    p = HoldPolicy(CFG)
    assert p.current.reason is HoldReason.NOT_RESUMED and p.latched
    # commands alone (fresh ones too) never release it
    for i in range(1, 4):
        assert p.check(now=1.0, index=i, received_at=1.0).reason is HoldReason.NOT_RESUMED
    p.resume(3)
    # the command received before the resume is not fresh
    assert p.check(now=1.0, index=3, received_at=1.0).reason is HoldReason.NOT_RESUMED
    assert p.check(now=1.01, index=4, received_at=1.01).reason is None
    assert not p.latched
    # later holds are transient again: a fresh command clears them without a resume
    assert p.check(now=2.0, index=4, received_at=1.01).reason is HoldReason.COMMAND_TIMEOUT
    assert p.check(now=2.0, index=5, received_at=2.0).reason is None


def test_a_latch_needs_a_new_resume_even_after_an_earlier_one():
    p = resumed()
    assert not p.check(now=0.0, index=1, received_at=0.0).hold
    v = p.latch(HoldReason.SEND_FAILED, "state not sent")
    assert v.text == "send_failed: state not sent" and reason_code(v.text) == "send_failed"
    assert p.check(now=0.0, index=2, received_at=0.0).reason is HoldReason.SEND_FAILED
    p.resume(2)
    assert p.check(now=0.0, index=3, received_at=0.0).reason is None


@pytest.mark.parametrize("kwargs, reason", [
    (dict(state_age=None), HoldReason.NO_STATE),
    (dict(state_age=0.021), HoldReason.STATE_STALE),
    (dict(state_age=math.nan), HoldReason.STATE_STALE),
    (dict(policy_alive=False), HoldReason.POLICY_LOST),
    (dict(index=0), HoldReason.NO_COMMAND),
    (dict(valid=False, detail="bad field"), HoldReason.COMMAND_INVALID),
    (dict(received_at=0.949), HoldReason.COMMAND_TIMEOUT),
    (dict(), None),
])
def test_each_rule_fires_alone(kwargs, reason):
    args = dict(now=1.0, index=1, received_at=1.0, state_age=0.0)
    args.update(kwargs)
    unlatched = HoldPolicy(HoldConfig(command_timeout_s=0.05, max_state_age_s=0.02, start_latched=False))
    assert unlatched.check(**args).reason is reason


def test_rules_fire_in_the_documented_order():
    fresh = HoldPolicy(CFG)
    # a missing or stale state is said before the start-up latch, which is said before everything else
    assert fresh.check(now=9.0, index=0, state_age=None).reason is HoldReason.NO_STATE
    assert fresh.check(now=9.0, index=0, state_age=1.0).reason is HoldReason.STATE_STALE
    assert fresh.check(now=9.0, index=3, received_at=0.0, valid=False, policy_alive=False).reason \
        is HoldReason.NOT_RESUMED
    p = resumed()
    # stale state beats a lost policy, a lost policy beats an invalid command, invalid beats old
    assert p.check(now=9.0, index=1, received_at=0.0, valid=False, policy_alive=False,
                   state_age=1.0).reason is HoldReason.STATE_STALE
    assert p.check(now=9.0, index=0, policy_alive=False).reason is HoldReason.NO_COMMAND  # before any command
    assert p.check(now=9.0, index=1, received_at=0.0, valid=False).reason is HoldReason.COMMAND_INVALID
    assert p.check(now=9.0, index=1, received_at=0.0, valid=False, policy_alive=False).reason \
        is HoldReason.POLICY_LOST


def test_a_lost_policy_latches_until_resume_and_a_fresh_command():
    """A router outage: the token goes, comes back with commands flowing, and the arm still holds.

    Only a resume followed by a command received after it releases the hold, as at the start."""
    p = resumed()
    assert p.check(now=0.0, index=1, received_at=0.0).reason is None
    assert p.check(now=0.01, index=2, received_at=0.01, policy_alive=False).reason is HoldReason.POLICY_LOST
    assert p.latched
    for i in range(3, 8):  # the token is back and fresh commands arrive: still latched
        assert p.check(now=0.01 * i, index=i, received_at=0.01 * i).reason is HoldReason.POLICY_LOST
    p.resume(7)
    assert p.check(now=0.08, index=7, received_at=0.07).reason is HoldReason.POLICY_LOST  # not fresh
    assert p.check(now=0.09, index=8, received_at=0.09).reason is None
    assert not p.latched


def test_an_imposed_hold_lasts_until_a_later_command():
    p = resumed(HoldConfig(command_timeout_s=None))
    assert p.check(now=0.0, index=5).reason is None
    p.hold(HoldReason.COMMAND_TIMEOUT, "late answer", latest_index=5)
    assert p.check(now=100.0, index=5).reason is HoldReason.COMMAND_TIMEOUT
    assert p.check(now=100.0, index=6).reason is None
    # without a timeout, age alone never holds
    assert p.check(now=1e9, index=6, received_at=0.0).reason is None


def test_vocabulary_and_config_checks():
    assert HOLD_REASONS == tuple(r.value for r in HoldReason)
    assert len(set(HOLD_REASONS)) == len(HOLD_REASONS)
    assert HoldPolicy(HoldConfig(start_latched=False)).current.reason is HoldReason.NO_COMMAND
    with pytest.raises(ConfigError, match="command_timeout_s=-1"):
        HoldConfig(command_timeout_s=-1)
    with pytest.raises(ConfigError, match="max_state_age_s=inf"):
        HoldConfig(max_state_age_s=math.inf)
