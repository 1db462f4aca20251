"""The safety rules: every doubtful case gives a hold with a reason, never the policy's command.

State and command age go through the shared hold policy (services.plant.hold) as the bridge runs it,
then the shared shaping (services.plant.shaping.decide, re-exported by the bridge's safety module)
shapes the command. Oracles: closed-form rotations (scipy's Rotation builds the quaternions) and the
rate limit's closed form k_n = min(target, k_0 + n·rate·dt).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.plant.hold import HoldConfig, HoldPolicy
from services.ros2_bridge.safety import Command, Measured, SafetyLimits, Stiffness, decide as shape, rate_limit

LIM = SafetyLimits(max_state_age=0.05, command_timeout=0.25, max_attractor_offset=0.08, max_stiffness=2000.0,
                   max_stiffness_rate=4000.0, hold_stiffness=50.0)
DT = 0.01
POS = np.array([0.4, 0.0, 0.5])
QUAT = np.array([0.0, 1.0, 0.0, 0.0])
Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


ROT = 30.0  # the profile's rotational stiffness [N m/rad]


def k(translational, rotational=ROT, nullspace=0.0) -> Stiffness:
    """What the controller holds: translational (3,) or a scalar per axis."""
    return Stiffness(np.broadcast_to(np.asarray(translational, float), 3).copy(), np.full(3, float(rotational)),
                     float(nullspace))


def decide(measured, command, limits, last, dt):
    """The bridge's tick: the hold policy (resumed, the policy alive) rules first, then the shaping.

    ``last`` is a Stiffness, or translational stiffness alone (rotational at the profile's, null-space 0)."""
    if not isinstance(last, Stiffness):
        last = k(last)
    gate = HoldPolicy(HoldConfig(command_timeout_s=limits.command_timeout, max_state_age_s=limits.max_state_age,
                                 start_latched=False))
    now = 10.0
    verdict = gate.check(now=now, index=0 if command is None else 1,
                         received_at=now - (0.0 if command is None else command.age),
                         valid=command is None or command.valid, detail="" if command is None else command.detail,
                         state_age=None if measured is None else measured.age)
    return shape(measured, command, limits, last, dt, verdict, rotational=ROT)


def measured(age: float = 0.005) -> Measured:
    return Measured(POS.copy(), QUAT.copy(), Q.copy(), age)


def command(**kw) -> Command:
    base = dict(mode="impedance", attractor=POS + [0.02, 0.0, 0.0], attractor_quat=None,
                stiffness=np.array([600.0, 600.0, 600.0]), nullspace_q=None, nullspace_stiffness=0.0, age=0.01)
    base.update(kw)
    return Command(**base)


def assert_hold(out, reason: str, with_pose: bool = True, last=None):
    assert out.mode == "hold" and out.safe_hold and out.hold_reason.startswith(reason), out.hold_reason
    if with_pose:
        np.testing.assert_array_equal(out.pose[0], POS)   # at the measured pose, not the commanded one
        np.testing.assert_array_equal(out.pose[1], QUAT)
        assert np.all(out.stiffness <= LIM.hold_stiffness)
    else:                                                   # nothing is sent: no pose, and the stiffness
        assert out.pose is None                             # fields repeat what the controller holds
        if last is not None:
            np.testing.assert_array_equal(out.stiffness, last)


def test_a_sound_command_is_forwarded():
    out = decide(measured(), command(), LIM, np.full(3, 600.0), DT)
    assert out.mode == "impedance" and not out.safe_hold
    np.testing.assert_array_equal(out.pose[0], POS + [0.02, 0.0, 0.0])
    np.testing.assert_array_equal(out.pose[1], QUAT)        # attractor_quat None keeps the measured orientation
    np.testing.assert_array_equal(out.stiffness, [600.0, 600.0, 600.0])


def test_missing_state_sends_nothing_never_a_stiffness_alone():
    assert_hold(decide(None, command(), LIM, np.full(3, 600.0), DT), "no_state", with_pose=False,
                last=np.full(3, 600.0))


@pytest.mark.parametrize("age", [0.051, 1.0, float("inf"), float("nan")])
def test_stale_state_holds_at_the_last_measured_pose_with_the_hold_stiffness(age):
    out = decide(measured(age), command(), LIM, np.full(3, 600.0), DT)
    assert_hold(out, "state_stale")                          # pose and stiffness together
    np.testing.assert_array_equal(out.stiffness, LIM.hold_stiffness)


def test_no_command_and_old_command_hold_at_the_measured_pose():
    assert_hold(decide(measured(), None, LIM, np.zeros(3), DT), "no_command")
    assert_hold(decide(measured(), command(age=0.3), LIM, np.full(3, 600.0), DT), "command_timeout")


@pytest.mark.parametrize("field, value", [
    ("attractor", np.array([np.nan, 0.0, 0.5])), ("attractor", np.array([np.inf, 0.0, 0.5])),
    ("stiffness", np.array([600.0, np.nan, 600.0])), ("attractor_quat", np.array([np.nan, 0, 0, 1.0])),
    ("nullspace_q", np.full(7, np.inf)), ("nullspace_stiffness", float("nan")),
])
def test_non_finite_command_holds(field, value):
    assert_hold(decide(measured(), command(**{field: value}), LIM, np.full(3, 600.0), DT), "command_invalid")


def test_invalid_command_marker_holds():
    cmd = command(valid=False, detail="field 'attractor[0]' must be finite")
    out = decide(measured(), cmd, LIM, np.full(3, 600.0), DT)
    assert_hold(out, "command_invalid")
    assert "attractor[0]" in out.hold_reason


@pytest.mark.parametrize("jump", [0.081, 0.5, 10.0])
def test_attractor_jump_beyond_the_limit_holds(jump):
    direction = np.array([1.0, 2.0, -2.0]) / 3.0
    out = decide(measured(), command(attractor=POS + jump * direction), LIM, np.full(3, 600.0), DT)
    assert_hold(out, "attractor_jump")


def test_attractor_just_inside_the_limit_is_forwarded():
    out = decide(measured(), command(attractor=POS + [0.0, 0.0, -0.079]), LIM, np.full(3, 600.0), DT)
    assert not out.safe_hold


def test_stiffness_rises_at_most_at_the_rate_limit_and_falls_at_once():
    last = np.array([100.0, 1000.0, 600.0])
    out = decide(measured(), command(stiffness=np.array([3000.0, 100.0, 640.0])), LIM, last, DT)
    # x: rise limited to 100 + 4000*0.01 = 140; y: fall at once to 100; z: rise of 40 allowed
    np.testing.assert_allclose(out.stiffness, [140.0, 100.0, 640.0])
    # repeated ticks converge to the ceiling, never above it
    k = np.zeros(3)
    for _ in range(100):
        k = decide(measured(), command(stiffness=np.full(3, 1e6)), LIM, k, DT).stiffness
    np.testing.assert_allclose(k, LIM.max_stiffness)


def test_leaving_a_hold_ramps_stiffness_up():
    hold = decide(measured(), None, LIM, np.full(3, 800.0), DT)
    assert np.all(hold.stiffness == LIM.hold_stiffness)
    out = decide(measured(), command(stiffness=np.full(3, 800.0)), LIM, hold.stiffness, DT)
    np.testing.assert_allclose(out.stiffness, LIM.hold_stiffness + LIM.max_stiffness_rate * DT)


def test_kinesthetic_is_zero_stiffness_at_the_measured_pose():
    out = decide(measured(), command(mode="kinesthetic", attractor=POS + 5.0), LIM, np.full(3, 600.0), DT)
    assert out.mode == "kinesthetic" and not out.safe_hold
    np.testing.assert_array_equal(out.rotational_stiffness, 0.0)
    assert out.nullspace_stiffness == 0.0
    np.testing.assert_array_equal(out.stiffness, 0.0)
    np.testing.assert_array_equal(out.pose[0], POS)


def test_the_policys_own_hold_mode_is_forwarded_as_a_hold_not_a_safe_hold():
    out = decide(measured(), command(mode="hold"), LIM, np.full(3, 600.0), DT)
    assert out.mode == "hold" and not out.safe_hold and out.hold_reason == ""
    np.testing.assert_array_equal(out.pose[0], POS)
    assert np.all(out.stiffness <= LIM.hold_stiffness)


def test_shaping_alone_never_makes_up_a_pose_or_forwards_nothing():
    assert_hold(shape(None, command(), LIM, k(600.0), DT), "no_state", with_pose=False, last=np.full(3, 600.0))
    assert_hold(shape(measured(), None, LIM, k(600.0), DT), "no_command")


def test_nullspace_target_is_clamped_near_the_measured_joints():
    target = Q + np.array([2.0, -2.0, 0.1, 0, 0, 0, 0])
    last = k(600.0, nullspace=LIM.max_nullspace_stiffness)
    out = decide(measured(), command(nullspace_q=target, nullspace_stiffness=100.0), LIM, last, DT)
    np.testing.assert_allclose(out.nullspace_q - Q, [0.5, -0.5, 0.1, 0, 0, 0, 0], atol=1e-12)
    assert out.nullspace_stiffness == LIM.max_nullspace_stiffness


def rotated(angle: float, axis=(0.3, -0.5, 0.8)) -> np.ndarray:
    """QUAT turned by ``angle`` [rad] about ``axis`` (base frame), wxyz."""
    r = Rotation.from_rotvec(angle * np.asarray(axis) / np.linalg.norm(axis)) * \
        Rotation.from_quat([QUAT[1], QUAT[2], QUAT[3], QUAT[0]])
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


@pytest.mark.parametrize("angle", [0.301, 0.8, 3.0])
def test_an_attractor_orientation_beyond_the_bound_holds(angle):
    out = decide(measured(), command(attractor_quat=rotated(angle)), LIM, np.full(3, 600.0), DT)
    assert_hold(out, "attractor_jump")
    assert "orientation" in out.hold_reason and f"{angle:.3f} rad" in out.hold_reason


@pytest.mark.parametrize("angle", [0.0, 0.1, 0.299])
def test_an_attractor_orientation_inside_the_bound_is_forwarded(angle):
    quat = rotated(angle)
    out = decide(measured(), command(attractor_quat=-quat), LIM, np.full(3, 600.0), DT)  # either sign: one rotation
    assert not out.safe_hold and out.mode == "impedance"
    np.testing.assert_allclose(out.pose[1], -quat)


def test_rotational_stiffness_ramps_up_leaving_kinesthetic_and_drops_at_once():
    last = Stiffness(np.zeros(3), np.full(3, ROT), 0.0)
    kin = decide(measured(), command(mode="kinesthetic"), LIM, last, DT)
    np.testing.assert_array_equal(kin.rotational_stiffness, 0.0)          # going compliant: at once
    s = kin.applied
    for n in range(1, 40):                                               # back to impedance: ramped
        s = decide(measured(), command(), LIM, s, DT).applied
        np.testing.assert_allclose(s.rotational, min(ROT, n * LIM.max_rotational_stiffness_rate * DT))
    np.testing.assert_allclose(s.rotational, ROT)


def test_leaving_kinesthetic_into_a_hold_ramps_the_rotational_stiffness_too():
    out = decide(measured(), None, LIM, Stiffness(np.zeros(3), np.zeros(3), 0.0), DT)
    assert_hold(out, "no_command")
    np.testing.assert_allclose(out.rotational_stiffness, LIM.max_rotational_stiffness_rate * DT)
    np.testing.assert_allclose(out.stiffness, LIM.max_stiffness_rate * DT)


def test_nullspace_stiffness_is_rate_limited_up_and_free_down():
    cmd = command(nullspace_q=Q + 0.1, nullspace_stiffness=15.0)
    s = k(600.0, nullspace=0.0)
    for n in range(1, 60):
        s = decide(measured(), cmd, LIM, s, DT).applied
        assert s.nullspace == pytest.approx(min(15.0, n * LIM.max_nullspace_stiffness_rate * DT), abs=1e-12)
    assert s.nullspace == pytest.approx(15.0)
    down = decide(measured(), command(nullspace_q=Q, nullspace_stiffness=1.0), LIM, s, DT)
    assert down.nullspace_stiffness == 1.0


def test_rate_limit_is_per_axis():
    np.testing.assert_allclose(rate_limit([10.0, 0.0], [0.0, 5.0], 100.0, 0.05), [5.0, 0.0])


def test_limits_validate():
    with pytest.raises(ValueError):
        SafetyLimits(max_state_age=0.0)
    with pytest.raises(ValueError):
        SafetyLimits(hold_stiffness=5000.0)
    with pytest.raises(ValueError):
        SafetyLimits(max_attractor_offset=float("nan"))
    with pytest.raises(ValueError, match="stale_periods"):
        SafetyLimits(stale_periods=0.5)


def test_orientation_offset_is_scipys_rotation_angle():
    from services.plant.shaping import orientation_offset

    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
        qa, qb = np.roll(a.as_quat(), 1), np.roll(b.as_quat(), 1)      # scipy is xyzw, ours wxyz
        expected = (a * b.inv()).magnitude()
        assert orientation_offset(qa, qb) == pytest.approx(expected, abs=1e-9)
        assert orientation_offset(-qa, qb) == pytest.approx(expected, abs=1e-9)   # either sign of q
