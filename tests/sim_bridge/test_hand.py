"""The simulated hand's force is bounded and needs damping; a person's push shows in ``f_ext``.

Oracles: the closed-form bound of a mass pushed by a bounded force against a damper (|v| <= F_max / c from
rest), the applied force itself (a force at the hand's centre of mass is, at the TCP, the same force),
and the wrench MuJoCo's own perturbation spring computes (``mjv_applyPerturbForce``).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from sim_bridge import PandaSim, SimConfig
from sim_bridge.viewer import MAX_MOUSE_FORCE_N, PlantViewer


def test_an_undamped_stiff_hand_is_refused():
    """Issue #32 item 8: a target at the box's corner, 1e4 N/m and no damping drove the arm to 45.9 m/s."""
    sim = PandaSim("box", seed=0)
    cfg = sim.config
    corner = [cfg.box_pos[0] + cfg.box_size / 2, cfg.box_pos[1] + cfg.box_size / 2, 0.0]
    start = sim.state().tcp_pos
    assert not sim.set_hand(corner, stiffness=1e4, damping=0.0)
    c_min = 2 * cfg.hand_damping_ratio_min * math.sqrt(1e4)
    assert not sim.set_hand(corner, stiffness=1e4, damping=0.99 * c_min)
    assert sim.hands_refused == 2
    sim.step(500)
    assert np.linalg.norm(sim.state().tcp_pos - start) < 1e-3  # no hand acted


def test_the_hands_force_is_bounded_and_the_arm_stays_slow():
    """The same target with the least damping allowed, for 2 s: the hand pushes with at most max_hand_force.

    From rest, a mass driven by a force of at most F against a damper c never moves faster than F / c; the
    arm's own controller only adds damping and a spring whose pull is bounded by the attractor clamp.
    """
    sim = PandaSim("box", seed=0)
    cfg = sim.config
    corner = [cfg.box_pos[0] + cfg.box_size / 2, cfg.box_pos[1] + cfg.box_size / 2, 0.0]
    c = 2 * cfg.hand_damping_ratio_min * math.sqrt(1e4)  # 100 N s/m
    assert sim.set_hand(corner, stiffness=1e4, damping=c)
    spring_max = cfg.hold_stiffness * cfg.max_attractor_distance
    speeds, forces = [], []
    for _ in range(2000):
        sim.step(1)
        speeds.append(float(np.linalg.norm(sim.state().twist[:3])))
        forces.append(float(np.linalg.norm(sim._f_applied)))
    assert sim.hand_force_capped > 0  # 1e4 N/m times the distance to the corner is far above the bound
    assert max(forces) <= cfg.max_hand_force * (1 + 1e-12)
    assert max(speeds) <= (cfg.max_hand_force + spring_max) / c, max(speeds)


def test_a_hand_below_the_bound_is_the_spring_and_damper_exactly():
    sim = PandaSim("free", seed=0)
    x = sim.state().tcp_pos
    target = x + np.array([0.0, 0.01, 0.0])
    assert sim.set_hand(target, stiffness=1000.0, damping=60.0)
    sim.step(1)
    st = sim.state()
    np.testing.assert_allclose(st.f_ext, 1000.0 * (target - x), rtol=1e-9)  # at rest: k (target - x)
    assert sim.hand_force_capped == 0


@pytest.mark.parametrize("body_name", ["hand", "tool"])
def test_a_push_on_the_hand_is_the_tcp_force(body_name):
    """Item 9 of issue #26: f_ext was 0 during a 23 N mouse push. A force F at the hand's centre of mass is F at
    the TCP (plus a torque, which f_ext does not carry)."""
    sim = PandaSim("free", seed=0)  # (in unplug the socket pushes back on the seated plug: that is in f_ext too)
    body = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, body_name)
    sim.command(None, None, mode="kinesthetic")
    sim.step(5)
    before = sim.state().f_ext
    push = np.array([0.0, 23.0, 0.0])
    assert sim.set_perturbation(body, np.r_[push, 0.0, 0.0, 0.0])
    sim.step(1)
    st = sim.state()
    np.testing.assert_allclose(st.f_ext - before, push, atol=1e-6 * 23.0)
    sim.clear_perturbation()
    sim.step(1)
    assert np.linalg.norm(sim.state().f_ext - before) < 1e-6


def test_a_push_adds_to_the_hand_on_the_same_link():
    sim = PandaSim("free", seed=0)
    x = sim.state().tcp_pos
    target = x + np.array([0.0, 0.0, 0.01])
    sim.set_hand(target, stiffness=1000.0, damping=60.0)
    push = np.array([5.0, 0.0, 0.0])
    sim.set_perturbation(sim._h.body, np.r_[push, 0.0, 0.0, 0.0])
    sim.step(1)
    np.testing.assert_allclose(sim.state().f_ext, 1000.0 * (target - x) + push, atol=1e-6)
    assert not sim.set_perturbation(sim._h.body, [np.nan] * 6) and not sim.set_perturbation(999, [0.0] * 6)


class _Handle:
    """What PlantViewer uses of MuJoCo's passive-viewer handle, without a window."""

    def __init__(self):
        self.perturb, self.user_scn, self.cam = mujoco.MjvPerturb(), None, mujoco.MjvCamera()
        self.opt = mujoco.MjvOption()

    def lock(self):
        import contextlib

        return contextlib.nullcontext()

    def is_running(self):
        return True

    def sync(self):
        pass

    def set_texts(self, _texts):
        pass


def _viewer(sim):
    handle = _Handle()
    viewer = PlantViewer(sim, launch=lambda *a, **k: handle, clock=lambda: 0.0)
    return viewer, handle.perturb


def _grab(viewer, pert, body, pull):
    """Select ``body`` as a double-click does (initPerturb), then move the reference by ``pull`` [m]."""
    pert.select, pert.localpos[:] = body, 0.0
    pert.active = int(mujoco.mjtPertBit.mjPERT_TRANSLATE)
    scn = mujoco.MjvScene(viewer.model, 1000)
    mujoco.mjv_updateScene(viewer.model, viewer.mirror, mujoco.MjvOption(), None, mujoco.MjvCamera(),
                           int(mujoco.mjtCatBit.mjCAT_ALL), scn)
    mujoco.mjv_initPerturb(viewer.model, viewer.mirror, scn, pert)
    pert.refselpos[:] = pert.refselpos + pull
    pert.refpos[:] = pert.refpos + pull


def test_the_mouse_force_is_mujocos_spring_capped_and_counted_in_f_ext():
    sim = PandaSim("free", seed=0)
    sim.command(None, None, mode="kinesthetic")
    viewer, pert = _viewer(sim)
    body = sim._h.body
    # a small pull: MuJoCo's own spring force, passed on as it is
    _grab(viewer, pert, body, np.array([0.0, 0.002, 0.0]))
    d = mujoco.MjData(viewer.model)
    d.qpos[:], d.qvel[:] = sim.data.qpos, sim.data.qvel
    mujoco.mj_forward(viewer.model, d)
    mujoco.mjv_applyPerturbForce(viewer.model, d, pert)
    expected = d.xfrc_applied[body].copy()
    assert 0.1 < np.linalg.norm(expected[:3]) < MAX_MOUSE_FORCE_N
    viewer.apply_perturbation()
    np.testing.assert_allclose(viewer.wrench, expected, rtol=1e-9)
    sim.step(1)
    np.testing.assert_allclose(sim.state().f_ext, expected[:3], atol=1e-6)
    # a long pull (the mouse far away, as after a hold of the findings: 141 N): scaled back onto the cap
    _grab(viewer, pert, body, np.array([0.0, 2.0, 0.0]))
    viewer.apply_perturbation()
    assert np.linalg.norm(viewer.wrench[:3]) == pytest.approx(MAX_MOUSE_FORCE_N, rel=1e-12)


def test_a_holding_arm_is_not_pulled_and_the_drag_goes_on_from_where_the_arm_is():
    sim = PandaSim("free", seed=0)
    viewer, pert = _viewer(sim)
    body = sim._h.body
    _grab(viewer, pert, body, np.array([0.0, 0.3, 0.0]))  # the mouse went on while the plant held
    viewer.hold_mouse = True
    viewer.apply_perturbation()
    assert not np.any(viewer.wrench)
    viewer.hold_mouse = False  # the hold ends: the spring was re-anchored at the link, nothing jumps
    viewer.apply_perturbation()
    assert np.linalg.norm(viewer.wrench[:3]) < 1e-6
    pert.refselpos[:] = pert.refselpos + [0.0, 0.001, 0.0]  # and the next mouse motion pulls a little
    viewer.apply_perturbation()
    assert 0.0 < np.linalg.norm(viewer.wrench[:3]) < 1.0


def test_hand_config_is_validated():
    from ilosa.errors import ConfigError

    with pytest.raises(ConfigError, match="max_hand_force"):
        SimConfig(max_hand_force=0.0)
    with pytest.raises(ConfigError, match="hand_damping_ratio_min"):
        SimConfig(hand_damping_ratio_min=-1.0)
