"""The motion envelope and the equilibrium rule of services.plant, as pure functions.

Oracles: closed forms (a ramp of v_max·dt per tick reaches a distance d in ceil(d / (v_max·dt)) ticks;
the slerp angle per tick is ω_max·dt, measured with scipy's Rotation), and the robots' published limits
copied here from their sources (franky-sim's fr3_clean.urdf, Franka's interface specification).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ilosa.errors import ConfigError
from services.plant.envelope import ENVELOPES, Envelope, envelope_for
from services.plant.equilibrium import Equilibrium, HoldLatch, slerp_towards
from services.plant.hold import HoldReason
from services.plant.shaping import Command, Measured, SafetyLimits, Stiffness, decide

FR3 = ENVELOPES["fr3"]
PANDA = ENVELOPES["panda"]
POS = np.array([0.4, 0.0, 0.5])
QUAT = np.array([0.0, 1.0, 0.0, 0.0])
Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
DT = 0.01


def wxyz(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z])


def test_the_defaults_are_the_robots_published_limits():
    # franky-sim c24ae82 assets/fr3_clean.urdf <limit velocity=...>, Franka's specification for the Panda
    assert FR3.joint_speed_limits == (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
    assert PANDA.joint_speed_limits == (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
    assert FR3.joint_lower[5] == 0.4398 and FR3.joint_upper[3] == -0.1169
    assert PANDA.joint_lower[3] == -3.0718 and PANDA.joint_upper[5] == 3.7525
    assert FR3.max_equilibrium_speed == 0.25   # ISO 10218-1 reduced speed
    assert FR3.max_tcp_speed < 1.7             # below both robots' Cartesian limits
    with pytest.raises(ConfigError, match="valid: panda, fr3"):
        envelope_for("ur5")


@pytest.mark.parametrize("field, value", [("max_tcp_speed", 0.0), ("joint_margin", -1.0),
                                          ("joint_speed_fraction", 1.5), ("speed_release_fraction", 1.5),
                                          ("speed_release_fraction", 0.0), ("max_equilibrium_speed", math.nan),
                                          ("workspace_lower", (0.0, 0.0)), ("workspace_upper", (-1.0, 0.0, 0.0))])
def test_a_bad_envelope_is_one_config_error_naming_the_value(field, value):
    with pytest.raises(ConfigError, match=field):
        FR3.replace({field: value})
    with pytest.raises(ConfigError, match="valid: robot"):
        FR3.replace({"max_speed": 1.0})


def test_inside_the_envelope_forwards():
    assert not FR3.check(POS, np.zeros(6), Q, np.zeros(7)).hold


@pytest.mark.parametrize("axis, value", [(0, 0.9), (1, -0.86), (2, 0.04), (2, 1.2)])
def test_a_tcp_outside_the_box_holds_workspace(axis, value):
    p = POS.copy()
    p[axis] = value
    v = FR3.check(p, np.zeros(6), Q, np.zeros(7))
    assert v.reason is HoldReason.WORKSPACE and "xyz"[axis] in v.detail
    np.testing.assert_array_equal(FR3.clip(p)[axis], np.clip(value, FR3.workspace_lower[axis],
                                                             FR3.workspace_upper[axis]))


def test_a_tcp_speed_over_the_limit_holds_speed_limit_and_at_it_does_not():
    twist = np.zeros(6)
    twist[:3] = np.array([3.0, 4.0, 0.0]) / 5.0 * FR3.max_tcp_speed
    assert not FR3.check(POS, twist, Q, np.zeros(7)).hold
    twist[:3] *= 1.001
    assert FR3.check(POS, twist, Q, np.zeros(7)).reason is HoldReason.SPEED_LIMIT
    twist = np.zeros(6)
    twist[3:] = 10.0  # angular speed alone is not this rule's
    assert not FR3.check(POS, twist, Q, np.zeros(7)).hold


@pytest.mark.parametrize("joint", range(7))
def test_a_joint_within_the_margin_or_too_fast_holds_joint_limit(joint):
    q = Q.copy()
    q[5] = 1.571
    q[joint] = FR3.joint_upper[joint] - 0.5 * FR3.joint_margin
    v = FR3.check(POS, np.zeros(6), q, np.zeros(7))
    assert v.reason is HoldReason.JOINT_LIMIT and f"joint {joint + 1}" in v.detail
    dq = np.zeros(7)
    dq[joint] = -FR3.joint_speed_fraction * FR3.joint_speed_limits[joint] * 1.01
    v = FR3.check(POS, np.zeros(6), Q, dq)
    assert v.reason is HoldReason.JOINT_LIMIT and f"joint {joint + 1} speed" in v.detail
    dq[joint] *= 0.98
    assert not FR3.check(POS, np.zeros(6), Q, dq).hold


def test_a_hold_latches_the_pose_it_began_at_until_it_ends():
    eq = Equilibrium(math.inf, math.inf)
    first = eq.hold(POS, QUAT, Q)
    for k in range(1, 50):  # the arm pushed away: the hold does not follow it
        held = eq.hold(POS + [0.001 * k, 0.0, 0.0], wxyz(Rotation.from_rotvec([0.0, 0.01 * k, 0.0])), Q + 0.01)
        np.testing.assert_array_equal(held.pos, POS)
        np.testing.assert_array_equal(held.quat, QUAT)
        np.testing.assert_array_equal(held.q, Q)
    assert held is first
    eq.track(POS, QUAT, POS, QUAT, DT)  # the hold ends
    np.testing.assert_array_equal(eq.hold(POS + 0.01, QUAT, Q).pos, POS + 0.01)  # the next one latches anew


def test_a_hold_outside_the_box_latches_its_projection_into_the_box():
    latch = HoldLatch(FR3.box)
    np.testing.assert_array_equal(latch.pose([1.0, 0.0, 0.02], QUAT).pos, [0.855, 0.0, 0.05])


def test_the_equilibrium_ramps_at_v_max_out_of_a_hold():
    eq = Equilibrium(FR3.max_equilibrium_speed, FR3.max_equilibrium_angular_speed)
    eq.hold(POS, QUAT, Q)
    target = POS + [0.03, 0.04, 0.0]  # 50 mm away
    step = FR3.max_equilibrium_speed * DT
    path = [eq.track(target, QUAT, POS, QUAT, DT).pos for _ in range(30)]
    d = np.linalg.norm(np.diff([POS, *path], axis=0), axis=1)
    assert np.all(d <= step + 1e-12)
    n = math.ceil(0.05 / step)
    np.testing.assert_allclose(d[:n - 1], step, rtol=1e-12)
    np.testing.assert_array_equal(path[n - 1], target)
    np.testing.assert_array_equal(path[-1], target)


def test_the_orientation_ramps_at_omega_max_the_short_way():
    eq = Equilibrium(math.inf, FR3.max_equilibrium_angular_speed)
    r0 = Rotation.from_quat([1.0, 0.0, 0.0, 0.0])  # x y z w: QUAT
    target = r0 * Rotation.from_rotvec([0.0, 0.0, 0.25])
    q_target = -wxyz(target)  # the other sign of the same rotation
    eq.follow(POS, wxyz(r0))
    prev = r0
    for k in range(30):
        q = eq.track(POS, q_target, POS, QUAT, DT).quat
        r = Rotation.from_quat([q[1], q[2], q[3], q[0]])
        step = (prev.inv() * r).magnitude()
        assert step <= FR3.max_equilibrium_angular_speed * DT + 1e-9
        prev = r
    assert (prev.inv() * target).magnitude() < 1e-9
    np.testing.assert_array_equal(slerp_towards(QUAT, -QUAT, 0.01), -QUAT)  # reached: as sent


def test_decide_holds_at_the_latched_pose_then_ramps_out_without_a_step():
    lim = SafetyLimits(hold_stiffness=50.0)
    eq = Equilibrium(0.25, 1.0, FR3.box)
    cmd = Command("hold", POS, None, np.full(3, 600.0), None, 0.0, 0.0)
    first = decide(Measured(POS, QUAT, Q, 0.0), cmd, lim, Stiffness.zero(), DT, eq=eq, envelope=FR3)
    pushed = decide(Measured(POS + [0.05, 0, 0], QUAT, Q, 0.0), cmd, lim, first.applied, DT, eq=eq, envelope=FR3)
    assert pushed.mode == "hold" and not pushed.safe_hold  # the policy's own hold: not a safe hold
    np.testing.assert_array_equal(pushed.pose[0], POS)      # at the pose of its start, not the pushed one
    go = Command("impedance", POS + [0.05, 0.0, 0.0], None, np.full(3, 600.0), None, 0.0, 0.0)
    out = decide(Measured(POS + [0.04, 0, 0], QUAT, Q, 0.0), go, lim, pushed.applied, DT, eq=eq, envelope=FR3)
    np.testing.assert_allclose(out.pose[0], POS + [0.0025, 0.0, 0.0])  # one v_max·dt from the hold pose
    far = Command("impedance", [0.9, 0.0, 0.5], None, np.full(3, 600.0), None, 0.0, 0.0)
    eq2 = Equilibrium(math.inf, math.inf)
    clipped = decide(Measured(np.array([0.84, 0.0, 0.5]), QUAT, Q, 0.0), far, lim, Stiffness.zero(), DT, eq=eq2,
                     envelope=FR3)
    np.testing.assert_array_equal(clipped.pose[0], [0.855, 0.0, 0.5])  # the attractor clipped into the box


#: a person guiding the arm: kinesthetic, no stiffness
GUIDE = Command("kinesthetic", None, None, np.zeros(3), None, 0.0, 0.0)


def _joint4(q4: float) -> np.ndarray:
    """Q with joint 4 at q4 [rad]."""
    q = Q.copy()
    q[3] = q4
    return q


def _guarded(env: Envelope, cmd: Command, hold_stiffness: float = 600.0):
    """One arm ticked as a backend ticks it: the shared hold policy (no timeout, not latched at the start) given a
    fresh command ``cmd`` every tick, then :func:`guard` and :func:`decide` at the measured pose. Returns
    tick(pos (3,) [m], q=Q (7,) [rad], twist=None (6,) [m/s, rad/s]: at rest) -> (verdict, output), and the
    equilibrium."""
    from services.plant.envelope import guard
    from services.plant.hold import HoldConfig, HoldPolicy

    gate = HoldPolicy(HoldConfig(command_timeout_s=None, start_latched=False))
    eq = Equilibrium(0.25, 1.0, env.box)
    lim = SafetyLimits(hold_stiffness=hold_stiffness)
    state = {"applied": Stiffness.zero(), "k": 0}

    def tick(pos, q=Q, twist=None):
        state["k"] += 1
        k = state["k"]
        twist = np.zeros(6) if twist is None else twist
        verdict = guard(env, eq, gate, gate.check(now=float(k), index=k), k, pos, QUAT, q, twist, np.zeros(7))
        out = decide(Measured(pos, QUAT, q, 0.0), cmd, lim, state["applied"], DT, verdict, eq=eq, envelope=env)
        state["applied"] = out.applied
        return verdict, out

    return tick, eq


def test_an_envelope_hold_latches_the_last_pose_inside_and_never_creeps():
    cmd = Command("impedance", POS + [0.07, 0, 0], None, np.full(3, 600.0), None, 0.0, 0.0)
    limit = FR3.joint_upper[3] - FR3.joint_margin  # where joint 4 starts to hold
    guarded, eq = _guarded(FR3, cmd, hold_stiffness=50.0)

    def tick(q4: float, x: float):
        return guarded(POS + [x, 0.0, 0.0], q=_joint4(q4))

    for i in range(4):  # inside, walking out
        v, out = tick(limit - 0.04 + 0.01 * i, 0.001 * i)
        assert not v.hold
    for i in range(3):  # past the margin (and the release band): hold at the last pose inside (x = 3 mm)
        v, out = tick(limit + 0.03, 0.004 + 0.001 * i)
        assert v.reason is HoldReason.JOINT_LIMIT and out.safe_hold
        np.testing.assert_array_equal(out.pose[0], POS + [0.003, 0.0, 0.0])
        assert out.nullspace_q[3] == pytest.approx(limit - 0.01, abs=1e-12)
    v, out = tick(limit + 0.01, 0.0035)  # pulled back, friction leaves it short: inside the release band
    assert not out.safe_hold
    np.testing.assert_allclose(out.pose[0], POS + [0.003 + 0.0025, 0.0, 0.0])  # ramps from the hold pose
    v, out = tick(limit + 0.02, 0.004)  # pushed further, still in the band: judged by the band, not held again
    assert not v.hold and not out.safe_hold
    v, out = tick(limit + 0.03, 0.005)  # past half the margin: held at the same pose inside, no creep
    assert v.reason is HoldReason.JOINT_LIMIT and out.safe_hold
    np.testing.assert_array_equal(out.pose[0], POS + [0.003, 0.0, 0.0])
    assert out.nullspace_q[3] == pytest.approx(limit - 0.01, abs=1e-12)
    v, out = tick(limit - 0.01, 0.003)  # inside: forwarding, and that is the new pose inside
    assert not v.hold and not out.safe_hold
    assert not eq.in_band  # strictly inside again: the next hold is entered at the full margin


def test_a_workspace_hold_latches_inside_the_box_and_ends_only_inside_it():
    """A kinesthetic arm (no stiffness to pull it in) that leaves the box's face: the hold latches the last pose
    inside moved ``workspace_release`` (1 cm) in from the face, so that friction, which leaves a held arm a few
    mm short of its pose, still leaves it inside; the hold does not end while the TCP is outside (before, it ended
    within 1 cm outside and the next kinesthetic tick held again, over and over)."""
    env = FR3.replace({"workspace_upper": (POS[0] + 0.05, 0.855, 1.19)})
    face = env.workspace_upper[0]
    guarded, _eq = _guarded(env, GUIDE)

    def tick(x: float):
        return guarded(np.array([x, POS[1], POS[2]]))

    v, out = tick(face - 0.001)  # inside, 1 mm from the face: guided freely
    assert not v.hold and not out.safe_hold
    for x in (face + 0.002, face + 0.004, face + 0.001, face + 0.0005):  # out, and pulled back to just outside
        v, out = tick(x)
        assert v.reason is HoldReason.WORKSPACE and out.safe_hold, x  # held until inside
        np.testing.assert_allclose(out.pose[0], [face - env.workspace_release, POS[1], POS[2]], atol=1e-12)
    v, out = tick(face - 0.004)  # back inside, friction 6 mm short of the hold pose: the hold ends
    assert not v.hold and not out.safe_hold
    assert env.inset_box[1][0] == pytest.approx(face - 0.01) and env.inset_box[0][2] == pytest.approx(
        env.workspace_lower[2] + 0.01)


def test_a_speed_hold_ends_only_at_the_release_speed_and_keeps_its_pose():
    """An arm pushed over the TCP speed limit and braking: the ``speed_limit`` hold goes on, at the pose it latched,
    while the speed is under the limit but over ``speed_release_fraction`` of it (0.4 m/s), and ends there, once,
    through the shared hold policy with a fresh command every tick. Without the band it ended at 0.49 m/s, and a
    push that went on was held and let go on alternate ticks."""
    guarded, eq = _guarded(FR3, Command("impedance", POS, None, np.full(3, 600.0), None, 0.0, 0.0))
    release = FR3.speed_release_fraction * FR3.max_tcp_speed

    def tick(speed: float, x: float):
        return guarded(POS + [x, 0.0, 0.0], twist=np.array([speed, 0.0, 0.0, 0.0, 0.0, 0.0]))

    assert release == pytest.approx(0.4)
    v, out = tick(0.3, 0.0)  # inside: forwarded, and that is the pose inside
    assert not v.hold and not out.safe_hold
    v, out = tick(0.55, 0.005)  # over the limit: held at the last pose inside
    assert v.reason is HoldReason.SPEED_LIMIT and out.safe_hold
    np.testing.assert_array_equal(out.pose[0], POS)
    for speed, x in ((0.49, 0.01), (0.45, 0.012), (0.41, 0.013), (0.49, 0.014)):  # under the limit, over release
        v, out = tick(speed, x)
        assert v.reason is HoldReason.SPEED_LIMIT and out.safe_hold, speed
        assert "release speed 0.400 m/s" in v.detail
        np.testing.assert_array_equal(out.pose[0], POS)  # the pose it began at, wherever the arm is
    v, out = tick(0.39, 0.014)  # at the release speed: the hold ends, and the equilibrium ramps from its pose
    assert not v.hold and not out.safe_hold and not eq.speed_band
    v, out = tick(0.45, 0.014)  # a new speed under the limit is not a hold: the band ended with the hold
    assert not v.hold and not out.safe_hold


def _kinesthetic_joint4(env):
    """A kinesthetic arm (no stiffness to pull it) at POS with joint 4 at q4 [rad] (:func:`_guarded`): returns
    tick(q4) -> (verdict, output) and the equilibrium."""
    guarded, eq = _guarded(env, GUIDE)
    return (lambda q4: guarded(POS, q=_joint4(q4))), eq


@pytest.mark.parametrize("env", [FR3, PANDA], ids=["fr3", "panda"])
def test_a_kinesthetic_arm_parked_in_the_release_band_is_not_held_and_released_by_turns(env):
    """Issue #25: a kinesthetic arm that the joint-limit hold leaves inside its release band (closer than
    ``joint_margin`` to the limit, farther than half of it), creeping towards the limit as the person leans on
    it (0.117 -> 0.123 rad in the log), was held and released on alternate ticks. Over 400 ticks (4 s of robot
    time at 100 Hz) it now makes at most one hold/release transition after the hold it entered by."""
    tick, eq = _kinesthetic_joint4(env)
    upper, margin = env.joint_upper[3], env.joint_margin
    v, out = tick(upper - 2 * margin)  # inside: guided freely
    assert not v.hold and not out.safe_hold
    v, out = tick(upper - 0.9 * margin)  # into the margin: held
    assert v.reason is HoldReason.JOINT_LIMIT and out.safe_hold
    held = []
    for k in range(400):  # parked in the band, creeping from 0.8 to 0.55 of the margin from the limit
        v, out = tick(upper - margin * (0.8 - 0.25 * k / 399))
        assert out.safe_hold == v.hold
        held.append(v.hold)
    transitions = sum(a != b for a, b in zip([True] + held, held))
    assert transitions <= 1, f"{transitions} hold/release transitions in 400 ticks"
    assert not held[-1] and eq.in_band  # released once, in the band, and judged by it


@pytest.mark.parametrize("env", [FR3, PANDA], ids=["fr3", "panda"])
def test_a_joint_that_keeps_going_towards_its_limit_is_held_before_half_the_margin(env):
    """After a release in the band the arm is judged by the band: a joint walking 1 mrad a tick towards its
    upper limit is forwarded while it is at least margin/2 from it and held on the first tick closer, at the last
    pose inside the strict envelope (margin/2 deeper than where the hold ends, so a held arm left a little short
    of its pose is still released); back inside the strict envelope the full margin applies again."""
    tick, eq = _kinesthetic_joint4(env)
    upper, margin = env.joint_upper[3], env.joint_margin
    tick(upper - 2 * margin)
    v, _ = tick(upper - 0.9 * margin)
    assert v.hold
    v, _ = tick(upper - 0.7 * margin)  # released in the band
    assert not v.hold and eq.in_band
    q4, first_held = upper - 0.7 * margin, None
    for _ in range(100):  # bounded: the limit is 35 ticks away
        q4 += 0.001
        v, out = tick(q4)
        if upper - q4 >= margin / 2 - 1e-12:
            assert not v.hold, q4
        else:
            assert v.reason is HoldReason.JOINT_LIMIT and out.safe_hold, q4
            first_held = q4
            break
    assert first_held is not None and upper - first_held < margin / 2
    assert upper - first_held > margin / 2 - 0.001 - 1e-12  # held on the first tick past margin/2
    assert out.nullspace_q[3] == pytest.approx(upper - 2 * margin, abs=1e-12)  # the last pose strictly inside
    for _ in range(5):  # still pushed further: held at the same pose
        q4 += 0.001
        v, out = tick(q4)
        assert v.hold and out.nullspace_q[3] == pytest.approx(upper - 2 * margin, abs=1e-12)
    v, out = tick(upper - 1.5 * margin)  # back inside the strict envelope
    assert not v.hold and not eq.in_band
    v, out = tick(upper - 0.9 * margin)  # into the margin again: held at the full margin
    assert v.reason is HoldReason.JOINT_LIMIT
    assert out.nullspace_q[3] == pytest.approx(upper - 1.5 * margin, abs=1e-12)
