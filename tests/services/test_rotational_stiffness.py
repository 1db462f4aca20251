"""The learned rotational stiffness on the wire and in every backend (``impedance.rotational_stiffness``).

Simulator: against the closed form of a rotational spring (steady rotation = torque / stiffness under a pure
torque on the hand). FCI law: the simulator's torque, recomputed (as tests/franka/test_law.py does). Shaping
(ROS 2 and FCI): clipped to ``max_rotational_stiffness`` and rate-limited; absent, the profile's constant.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from ilosa.errors import SchemaError
from ilosa.orientation import quat_error
from services import schemas
from services.franka.law import FrankaLaw, Gains, Setpoint, pose_from_franka
from services.plant.shaping import Measured, SafetyLimits, Stiffness, decide, decode_command
from services.ros2_bridge.profiles import stiffness_slots
from sim_bridge import PandaSim

from ..franka.test_law import franka_arrays


def _impedance(**extra):
    return {"t": 1.0, "seq": 3, "state_seq": 2, "mode": "impedance", "attractor": [0.4, 0.0, 0.4],
            "attractor_quat": [0.0, 1.0, 0.0, 0.0], "stiffness": [600.0, 600.0, 600.0], "nullspace_q": None,
            "nullspace_stiffness": 5.0, **extra}


def test_the_field_is_optional_bounded_and_round_trips():
    assert schemas.decode("impedance", schemas.encode("impedance", _impedance())).get("rotational_stiffness") is None
    got = schemas.decode("impedance", schemas.encode("impedance", _impedance(rotational_stiffness=[10.0, 20.0, 45.0])))
    np.testing.assert_array_equal(got["rotational_stiffness"], [10.0, 20.0, 45.0])
    for bad in ([-1.0, 0.0, 0.0], [1.0, 2.0], [math.nan, 1.0, 1.0], [1e9, 0.0, 0.0]):
        with pytest.raises(SchemaError):
            schemas.encode("impedance", _impedance(rotational_stiffness=bad))


def _hand_body(sim: PandaSim) -> int:
    site = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_SITE, sim.config.ee_site)
    return int(sim.model.site_bodyid[site])


@pytest.mark.parametrize("k_rot", [None, (12.0, 24.0, 40.0)])
def test_sim_steady_rotation_is_torque_over_the_commanded_stiffness(k_rot):
    sim = PandaSim("free")
    st = sim.state()
    assert sim.command(st.tcp_pos, [2000.0] * 3, attractor_quat=st.tcp_quat, rotational_stiffness=k_rot)
    tau = np.array([0.3, -0.4, 0.35])  # a pure torque on the hand [N m], base frame
    assert sim.set_perturbation(_hand_body(sim), np.r_[0.0, 0.0, 0.0, tau])
    sim.step(4000)
    k = np.full(3, sim.config.rotational_stiffness) if k_rot is None else np.asarray(k_rot)
    turned = quat_error(sim.state().tcp_quat, st.tcp_quat)  # rotation of the TCP from the attractor [rad]
    # K e = -tau at rest, e = attractor - TCP: the TCP turns by tau/K (small angles: <= 0.033 rad here)
    np.testing.assert_allclose(turned * k, tau, rtol=0.03, atol=2e-3)


def test_sim_clamps_the_rotational_stiffness_and_the_safe_modes_ignore_it():
    sim = PandaSim("free")
    st = sim.state()
    assert sim.command(st.tcp_pos, [600.0] * 3, rotational_stiffness=[1e6, -5.0, 30.0])
    np.testing.assert_array_equal(sim.current_command.rotational_stiffness,
                                  [sim.config.max_rotational_stiffness, 0.0, 30.0])
    assert sim.command(st.tcp_pos, [600.0] * 3, rotational_stiffness=[np.nan, 1.0, 1.0]) is False
    assert sim.command(st.tcp_pos, [600.0] * 3, mode="hold", rotational_stiffness=[1.0, 1.0, 1.0])
    assert sim.current_command.rotational_stiffness is None  # the hold keeps the configured constant


def test_the_franka_law_applies_the_commanded_rotational_stiffness_as_the_simulator_does():
    sim = PandaSim("free", seed=0)
    tcp = sim.state().tcp_pos
    assert sim.command(tcp + [0.01, 0.0, 0.0], [600.0, 400.0, 800.0], attractor_quat=[0.0, 1.0, 0.0, 0.08],
                       rotational_stiffness=[10.0, 50.0, 25.0])
    sim.step(37)
    q, dq, o_t_ee, jac, mass, bias = franka_arrays(sim)
    sim._control()
    expected = sim._tau.copy()
    cmd, c = sim.current_command, sim.config
    gains = Gains(c.rotational_stiffness, c.damping_ratio, c.nullspace_damping_min, c.kinesthetic_damping,
                  c.hold_stiffness, c.nullspace_stiffness, c.max_attractor_distance, friction=(0.0,) * 7)
    pos, quat = pose_from_franka(o_t_ee)
    law = FrankaLaw(gains)
    law.install(Setpoint(cmd.mode, cmd.attractor, cmd.attractor_quat, cmd.stiffness, cmd.nullspace_q,
                         cmd.nullspace_stiffness, cmd.rotational_stiffness))
    np.testing.assert_allclose(law.torque(q, dq, pos, quat, jac, mass, bias), expected, rtol=1e-9, atol=1e-9)
    constant = FrankaLaw(gains)  # without it, the gains' constant: another torque
    constant.install(Setpoint(cmd.mode, cmd.attractor, cmd.attractor_quat, cmd.stiffness, cmd.nullspace_q,
                              cmd.nullspace_stiffness))
    assert np.abs(constant.torque(q, dq, pos, quat, jac, mass, bias) - expected).max() > 0.05


def test_shaping_clips_and_rate_limits_it_and_the_ros_slots_carry_it():
    limits = SafetyLimits()
    measured = Measured(np.array([0.4, 0.0, 0.4]), np.array([0.0, 1.0, 0.0, 0.0]), np.zeros(7), 0.0)
    last = Stiffness(np.full(3, 600.0), np.full(3, 30.0), 5.0)
    cmd = decode_command(schemas.encode("impedance", _impedance(rotational_stiffness=[10.0, 45.0, 500.0])),
                         None, None)
    out = decide(measured, cmd, limits, last, 0.05, rotational=30.0)
    assert out.hold_reason == ""
    # decreases at once; increases by at most max_rotational_stiffness_rate * dt; never above the ceiling
    np.testing.assert_allclose(out.rotational_stiffness,
                               [10.0, 30.0 + limits.max_rotational_stiffness_rate * 0.05,
                                min(limits.max_rotational_stiffness, 30.0 + limits.max_rotational_stiffness_rate * 0.05)])
    later = decide(measured, cmd, limits, out.applied, 1.0, rotational=30.0)
    np.testing.assert_allclose(later.rotational_stiffness, [10.0, 45.0, limits.max_rotational_stiffness])
    slots = stiffness_slots(later)
    assert [slots[s] for s in ("krx", "kry", "krz")] == [10.0, 45.0, limits.max_rotational_stiffness]
    plain = decode_command(schemas.encode("impedance", _impedance()), None, None)
    np.testing.assert_allclose(decide(measured, plain, limits, later.applied, 1.0, rotational=30.0)
                               .rotational_stiffness, [30.0, 30.0, 30.0])
