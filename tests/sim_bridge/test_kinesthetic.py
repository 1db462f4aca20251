"""Kinesthetic teaching: the virtual hand moves a gravity-compensated arm; the arm stays put when let go."""

import numpy as np

from sim_bridge import PandaSim


def guide(sim, path):
    """Drag the hand along ``path`` (k, 3), one point per 1 ms step; returns the TCP trace."""
    trace = []
    for p in path:
        sim.set_hand(p)
        sim.step()
        trace.append(sim.state().tcp_pos)
    return np.array(trace)


def test_kinesthetic_follows_hand_and_stays_put_when_let_go():
    sim = PandaSim("free")
    p0 = sim.state().tcp_pos
    assert sim.command(None, None, mode="kinesthetic")
    assert sim.state().mode == "kinesthetic"
    s = np.linspace(0, 1, 1000)[:, None]
    path = p0 + s * np.array([0.0, 0.10, 0.05])  # 11 cm in 1 s
    trace = guide(sim, path)
    lag = np.linalg.norm(trace - path, axis=1)
    assert lag.max() < 0.03  # a few cm behind a brisk hand
    # the recorded demonstration is the arm's motion, not the hand's path
    assert lag[500] > 1e-3
    guide(sim, np.repeat(path[-1:], 1000, axis=0))  # the person holds still for 1 s
    assert np.linalg.norm(sim.state().tcp_pos - path[-1]) < 1e-3
    sim.set_hand(None)
    before = sim.state().tcp_pos
    sim.step(2000)
    assert np.linalg.norm(sim.state().tcp_pos - before) < 1e-3  # drift under 1 mm in 2 s


def test_kinesthetic_has_no_translational_stiffness_but_keeps_orientation():
    sim = PandaSim("free")
    st = sim.state()
    sim.command(None, None, mode="kinesthetic")
    sim.apply_force([3.0, 0.0, 0.0])  # a light push keeps the arm moving: nothing springs back
    sim.step(1000)
    moved = sim.state().tcp_pos - st.tcp_pos
    assert moved[0] > 0.05
    assert abs(abs(sim.state().tcp_quat @ st.tcp_quat) - 1) < 1e-3
    # a malformed hand target is refused and changes nothing
    assert sim.set_hand([np.nan, 0, 0]) is False
    assert sim.apply_force([1, 2]) is False


def test_back_to_impedance_after_teaching():
    sim = PandaSim("free")
    p0 = sim.state().tcp_pos
    sim.command(None, None, mode="kinesthetic")
    guide(sim, np.repeat(p0[None] + [0.05, 0, 0], 1500, axis=0))
    sim.set_hand(None)
    assert sim.command(p0, [600, 600, 600])
    sim.step(2500)
    np.testing.assert_allclose(sim.state().tcp_pos, p0, atol=1e-3)
