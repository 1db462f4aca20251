"""Malformed commands are refused and leave the arm on its previous safe command; out-of-range ones are clamped."""

import numpy as np
import pytest

from sim_bridge import PandaSim, SimConfig


@pytest.fixture
def sim():
    s = PandaSim("free")
    p = s.state().tcp_pos
    assert s.command(p + [0.02, 0, 0], [600, 600, 600])
    s.step(1500)
    return s


BAD = [
    dict(attractor=[np.nan, 0, 0.3], stiffness=[600, 600, 600]),
    dict(attractor=[0.4, 0, 0.3], stiffness=[np.inf, 600, 600]),
    dict(attractor=[0.4, 0, 0.3], stiffness=[600, 600]),
    dict(attractor=[[0.4, 0, 0.3]], stiffness=[600, 600, 600]),
    dict(attractor="up", stiffness=[600, 600, 600]),
    dict(attractor=None, stiffness=[600, 600, 600]),
    dict(attractor=[0.4, 0, 0.3], stiffness=[600, 600, 600], attractor_quat=[0, 0, 0, 0]),
    dict(attractor=[0.4, 0, 0.3], stiffness=[600, 600, 600], attractor_quat=[1, 0, np.nan, 0]),
    dict(attractor=[0.4, 0, 0.3], stiffness=[600, 600, 600], nullspace_q=[0.0] * 6),
    dict(attractor=[0.4, 0, 0.3], stiffness=[600, 600, 600], nullspace_q=[0.0] * 7,
         nullspace_stiffness=float("nan")),
    dict(attractor=[0.4, 0, 0.3], stiffness=[600, 600, 600], mode="fly"),
]


@pytest.mark.parametrize("bad", BAD)
def test_malformed_command_is_refused_and_previous_stays(sim, bad):
    before = sim.current_command
    pos = sim.state().tcp_pos
    assert sim.command(**bad) is False
    assert sim.refused_commands == 1
    assert sim.current_command is before
    sim.step(500)
    assert np.linalg.norm(sim.state().tcp_pos - pos) < 1e-4


def test_stiffness_is_clamped_to_range(sim):
    p = sim.state().tcp_pos
    assert sim.command(p, [1e9, -50.0, 1000.0])
    np.testing.assert_allclose(sim.current_command.stiffness, [4000.0, 0.0, 1000.0])
    assert sim.refused_commands == 0


def test_far_attractor_is_pulled_back_to_max_distance():
    sim = PandaSim("free", SimConfig(max_attractor_distance=0.05))
    p = sim.state().tcp_pos
    assert sim.command(p + [5.0, 0, 0], [600, 600, 600])
    np.testing.assert_allclose(sim.current_command.attractor, p + [0.05, 0, 0], atol=1e-12)
    sim.step(2500)
    np.testing.assert_allclose(sim.state().tcp_pos, p + [0.05, 0, 0], atol=5e-4)


def test_zero_order_hold_between_commands(sim):
    target = sim.current_command.attractor
    sim.step(2000)
    np.testing.assert_allclose(sim.state().tcp_pos, target, atol=1e-5)


def test_hold_keeps_the_pose_where_it_was_entered_and_is_compliant(sim):
    p = sim.state().tcp_pos
    sim.hold()
    cmd = sim.current_command
    assert cmd.mode == "hold" and sim.state().mode == "hold"
    np.testing.assert_allclose(cmd.attractor, p)
    np.testing.assert_allclose(cmd.stiffness, 200.0)
    sim.apply_force([5.0, 0, 0])
    sim.step(2000)
    assert sim.command([np.nan] * 3, None, mode="hold")  # hold ignores the attractor and is never refused
    np.testing.assert_allclose(sim.current_command.attractor, p)  # re-entering keeps the first pose
    assert (sim.state().tcp_pos - p)[0] == pytest.approx(5.0 / 200.0, rel=0.02)


def test_state_and_readouts_are_finite_and_json_able(sim):
    import json

    st = sim.state()
    json.dumps(st.to_dict())
    assert st.tcp_pos.shape == (3,) and st.tcp_quat.shape == (4,) and st.twist.shape == (6,)
    assert st.q.shape == (7,) and st.dq.shape == (7,) and st.f_ext.shape == (3,)
    assert np.all(np.abs(st.tau) <= np.array([87, 87, 87, 87, 12, 12, 12]) + 1e-12)
