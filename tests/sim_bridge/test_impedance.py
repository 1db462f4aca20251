"""Closed-loop behaviour of the Cartesian impedance controller against F = K dx."""

import numpy as np
import pytest

from sim_bridge import PandaSim


@pytest.mark.parametrize("k", [600.0, 2000.0])
def test_steady_deflection_is_force_over_stiffness(k):
    sim = PandaSim("free")
    p0 = sim.state().tcp_pos
    assert sim.command(p0, [k, k, k])
    force = np.array([10.0, -7.0, 5.0])
    sim.apply_force(force)
    sim.step(3000)
    st = sim.state()
    np.testing.assert_allclose((st.tcp_pos - p0) * k, force, rtol=0.01)
    np.testing.assert_allclose(st.f_ext, force, rtol=0.01)  # the estimate sees the applied force


def test_anisotropic_stiffness_per_axis():
    sim = PandaSim("free")
    p0 = sim.state().tcp_pos
    k = np.array([600.0, 2000.0, 1200.0])
    sim.command(p0, k)
    force = np.array([-8.0, 12.0, -6.0])
    sim.apply_force(force)
    sim.step(3000)
    np.testing.assert_allclose((sim.state().tcp_pos - p0) * k, force, rtol=0.01)


@pytest.mark.parametrize("axis", [0, 2])
def test_10cm_step_at_600_settles_without_overshoot(axis):
    sim = PandaSim("free")
    p0 = sim.state().tcp_pos
    step = np.zeros(3)
    step[axis] = 0.10
    sim.command(p0 + step, [600.0, 600.0, 600.0])
    x = []
    for _ in range(250):
        sim.step(10)
        x.append(sim.state().tcp_pos[axis] - p0[axis])
    x = np.array(x)
    assert x.max() - 0.10 < 0.001  # overshoot under 1 mm
    assert abs(x[-1] - 0.10) < 0.001  # settled by 2.5 s
    assert np.argmax(x > 0.098) * 0.01 < 1.5  # 98 % within 1.5 s: damped, not sluggish


def test_stable_at_max_stiffness():
    sim = PandaSim("free")
    p0 = sim.state().tcp_pos
    target = p0 + [0.05, -0.05, 0.05]
    sim.command(target, [4000.0, 4000.0, 4000.0])
    peak = 0.0
    for _ in range(150):
        sim.step(10)
        peak = max(peak, float(np.abs(sim.state().dq).max()))
    st = sim.state()
    assert np.linalg.norm(st.tcp_pos - target) < 1e-4
    assert np.abs(st.dq).max() < 1e-3
    assert peak < 3.0  # [rad/s], no wild transient
    # and it rejects a force step without ringing
    sim.apply_force([20.0, 0.0, 0.0])
    sim.step(1500)
    assert (sim.state().tcp_pos - target)[0] == pytest.approx(20.0 / 4000.0, rel=0.01)


def test_orientation_is_held_by_rotational_stiffness():
    sim = PandaSim("free")
    st = sim.state()
    sim.command(st.tcp_pos, [600, 600, 600])
    sim.step(500)
    q1 = sim.state().tcp_quat
    assert abs(abs(q1 @ st.tcp_quat) - 1) < 1e-8
    # a commanded 0.1 rad turn about base z is reached
    half = 0.05
    qz = np.array([np.cos(half), 0, 0, np.sin(half)])
    w1, v1 = qz[0], qz[1:]
    w2, v2 = st.tcp_quat[0], st.tcp_quat[1:]
    target = np.r_[w1 * w2 - v1 @ v2, w1 * v2 + w2 * v1 + np.cross(v1, v2)]
    sim.command(st.tcp_pos, [600, 600, 600], attractor_quat=target)
    sim.step(2000)
    assert abs(abs(sim.state().tcp_quat @ target) - 1) < 1e-6


def test_nullspace_attractor_moves_posture_not_tcp():
    sim = PandaSim("free")
    st = sim.state()
    qn = st.q.copy()
    qn[0] += 0.3
    qn[2] -= 0.3
    sim.command(st.tcp_pos, [2000, 2000, 2000], nullspace_q=qn, nullspace_stiffness=20.0)
    sim.step(3000)
    after = sim.state()
    assert np.linalg.norm(after.q - st.q) > 0.05  # the posture moved toward qn
    assert np.linalg.norm(after.tcp_pos - st.tcp_pos) < 2e-4  # the TCP stayed on its attractor
