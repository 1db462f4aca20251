"""The franka law is the simulator's law: same torques from the same state; limits, poses and signs.

The oracle for the first test is :class:`sim_bridge.PandaSim` itself: after a step, the torque its
controller wrote is recomputed by :class:`services.franka.law.FrankaLaw` from the quantities libfranka
would deliver (Jacobian, mass matrix, bias terms, ``O_T_EE`` column-major), to round-off.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ilosa.errors import ConfigError
from services.franka.law import (FR3_FRICTION, FrankaLaw, Gains, Setpoint, f_ext_from_franka, friction_compensation,
                                 limit_torque, pose_from_franka)
from scipy.optimize import brentq

from sim_bridge import PandaSim


def franka_arrays(sim: PandaSim):
    """What libfranka would hand over, from the simulator's MuJoCo state (the state _control saw)."""
    m, d = sim.model, sim.data
    site = sim._h.site
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, site)
    mass = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, mass)
    o_t_ee = np.eye(4)
    o_t_ee[:3, :3] = d.site_xmat[site].reshape(3, 3)
    o_t_ee[:3, 3] = d.site_xpos[site]
    return (d.qpos[:7].copy(), d.qvel[:7].copy(), o_t_ee.ravel(order="F"), np.vstack([jp, jr]), mass,
            d.qfrc_bias.copy())


@pytest.mark.parametrize("mode", ["impedance", "kinesthetic", "hold"])
def test_the_franka_law_reproduces_the_simulators_torque(mode):
    sim = PandaSim("free", seed=0)
    tcp = sim.state().tcp_pos
    q0 = sim.start_q
    assert sim.command(tcp + [0.03, -0.02, 0.01], [600.0, 400.0, 800.0], attractor_quat=[0.0, 1.0, 0.0, 0.05],
                       nullspace_q=q0 + 0.1, nullspace_stiffness=8.0, mode=mode)
    sim.step(37)  # the arm is moving: damping, Coriolis and the null-space damping all matter
    q, dq, o_t_ee, jac, mass, bias = franka_arrays(sim)  # the state the next _control will see
    sim._control()
    expected = sim._tau.copy()
    cmd = sim.current_command
    c = sim.config
    law = FrankaLaw(Gains(c.rotational_stiffness, c.damping_ratio, c.nullspace_damping_min, c.kinesthetic_damping,
                          c.hold_stiffness, c.nullspace_stiffness, c.max_attractor_distance, friction=(0.0,) * 7))
    law.install(Setpoint(cmd.mode, cmd.attractor, cmd.attractor_quat, cmd.stiffness, cmd.nullspace_q,
                         cmd.nullspace_stiffness))
    pos, quat = pose_from_franka(o_t_ee)
    # the simulator's bias holds gravity too; on the robot it is compensated, so it enters here as "coriolis"
    got = law.torque(q, dq, pos, quat, jac, mass, bias)
    # M^-1 J^T by LAPACK's Cholesky here, by mj_solveM's LDL there: equal to round-off (~1e-10 relative)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9)
    assert np.abs(expected).max() > 0.5  # a real torque, not zeros on both sides


def test_limit_torque_clips_then_bounds_the_rate_per_1_ms():
    rng = np.random.default_rng(1)
    limits = np.array([87.0] * 4 + [12.0] * 3)
    last = np.zeros(7)
    for _ in range(300):
        tau = rng.normal(0, 60, 7)
        out, sat, rl = limit_torque(tau, last, limits, 990.0)
        for i in range(7):  # oracle: the two clips, one joint at a time
            want = min(max(tau[i], -limits[i]), limits[i])
            want = min(max(want, last[i] - 0.99), last[i] + 0.99)
            assert out[i] == want
        assert sat == bool(np.any(np.abs(tau) > limits))
        assert rl == bool(np.any(out != np.clip(tau, -limits, limits)))
        assert np.all(np.abs(out - last) <= 0.99 + 1e-12) and np.all(np.abs(out) <= limits)
        last = out


def test_pose_from_column_major_o_t_ee():
    quat = np.array([0.3, -0.5, 0.7, 0.2])
    quat /= np.linalg.norm(quat)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, quat)
    t = np.eye(4)
    t[:3, :3] = rot.reshape(3, 3)
    t[:3, 3] = [0.4, -0.1, 0.3]
    pos, q = pose_from_franka(t.ravel(order="F"))  # libfranka: column-major
    np.testing.assert_allclose(pos, [0.4, -0.1, 0.3])
    np.testing.assert_allclose(q, quat, atol=1e-12)
    _, qn = pose_from_franka((t @ np.diag([1, 1, 1, 1.0])).ravel(order="F"))
    assert qn[0] >= 0


def test_f_ext_is_the_environment_on_the_robot():
    # libfranka: O_F_ext_hat_K > 0 when the robot pushes on the environment (include/franka/robot_state.h);
    # the hand pressing down on a table (robot on environment: -z) means the table pushes the robot up (+z)
    np.testing.assert_array_equal(f_ext_from_franka([0.0, 0.0, -5.0, 0.1, 0.2, 0.3]), [0.0, 0.0, 5.0])


def test_friction_compensation_helps_the_spring_only_and_never_exceeds_the_friction():
    """Closed form: f_i tanh(tau_s,i / (w f_i)) with the spring's joint torque J^T (K e) of the law's own state."""
    sim = PandaSim("free", seed=0)
    tcp = sim.state().tcp_pos
    sim.command(tcp + [0.002, -0.001, 0.0015], [2000.0] * 3, mode="impedance")
    sim.step(5)
    q, dq, o_t_ee, jac, mass, bias = franka_arrays(sim)
    pos, quat = pose_from_franka(o_t_ee)
    attractor = tcp + [0.002, -0.001, 0.0015]
    sp = Setpoint("impedance", attractor, quat.copy(), np.full(3, 2000.0), sim.start_q, 0.0)
    plain, comp = FrankaLaw(Gains(friction=(0.0,) * 7)), FrankaLaw(Gains())  # the default: franky-sim's friction
    assert Gains().friction == FR3_FRICTION
    for law in (plain, comp):
        law.install(sp)
    extra = comp.torque(q, dq, pos, quat, jac, mass, bias) - plain.torque(q, dq, pos, quat, jac, mass, bias)
    f = np.array(FR3_FRICTION)
    spring = jac[:3].T @ (2000.0 * (attractor - pos))  # the orientation target is the measured one: no turn
    np.testing.assert_allclose(extra, f * np.tanh(spring / (0.5 * f)), rtol=1e-6, atol=1e-9)
    assert np.all(np.abs(extra) <= f) and np.all(np.sign(extra) == np.sign(spring))
    assert np.abs(extra).max() > 0.3  # a 2 mm error at 2000 N/m: most of the friction is helped

    kin = FrankaLaw(Gains(friction=FR3_FRICTION))
    kin.install(Setpoint("kinesthetic", attractor, quat.copy(), np.zeros(3), sim.start_q, 0.0))
    kin.torque(q, dq, pos, quat, jac, mass, bias)
    np.testing.assert_allclose(kin.friction_torque, 0.0, atol=1e-9)  # guided by hand: no help
    plain_kin = FrankaLaw(Gains(friction=(0.0,) * 7))
    plain_kin.install(Setpoint("kinesthetic", attractor, quat.copy(), np.zeros(3), sim.start_q, 0.0))
    np.testing.assert_array_equal(kin.torque(q, dq, pos, quat, jac, mass, bias),
                                  plain_kin.torque(q, dq, pos, quat, jac, mass, bias))
    np.testing.assert_array_equal(friction_compensation(np.zeros(7), f, 0.5 * f), 0.0)


def test_friction_compensation_leaves_a_third_of_the_static_error():
    # one joint against Coulomb friction f: the spring torque x at rest solves x + f tanh(x / (w f)) = f
    f, w = 1.137, 0.5
    x = brentq(lambda x: x + float(friction_compensation(np.array([x]), np.array([f]), np.array([w * f]))[0]) - f,
               0.0, f)
    assert 0.36 * f < x < 0.38 * f  # the law's docstring: 0.37 f (without compensation: f)


@pytest.mark.parametrize("bad", [(1.0,) * 6, (-0.1,) + (1.0,) * 6, (float("nan"),) * 7, (3.0,) * 7, "none"])
def test_friction_must_be_seven_bounded_torques(bad):
    with pytest.raises(ConfigError, match="friction="):
        Gains(friction=bad)
