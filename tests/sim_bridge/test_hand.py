"""The simulated hand's force is bounded and needs damping; a person's push shows in ``f_ext``.

Oracles: the closed-form bound of a mass pushed by a bounded force against a damper (|v| <= F_max / c from
rest), the applied force itself (a force at the hand's centre of mass is, at the TCP, the same force),
the closed-form spring of the mouse's pull at rest (k (g - s), at most F_max), and the envelope's own TCP speed
limit (``services.plant.envelope``), measured in robot time.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from sim_bridge import PandaSim, SimConfig
from sim_bridge.hand import PULL, pull_wrench
from sim_bridge.viewer import (MAX_MOUSE_FORCE_N, MOUSE_DAMPING, MOUSE_SETTLE_S, MOUSE_SPEED, MOUSE_STIFFNESS,
                               TCP_SPEED_LIMIT, PlantViewer)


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


def _pull_vector(g, h, k=MOUSE_STIFFNESS, c=MOUSE_DAMPING, f_max=MAX_MOUSE_FORCE_N, v_h=MOUSE_SPEED):
    """A pull on a link at the origin (identity frame), grabbed at its origin, at rest, its hand's point at ``h``."""
    p = np.zeros(PULL)
    p[0:3], p[6:9], p[12], p[13:16], p[16] = g, (k, c, f_max), 1.0, h, v_h
    return p


def test_the_pull_is_a_spring_capped_at_f_max_behind_a_hand_that_walks_at_its_speed():
    """The closed form of sim_bridge.hand.pull_wrench, one step of dt at a time, the grabbed point at rest."""
    frame, dt, w = (np.zeros(3), np.eye(3).ravel(), np.zeros(3)), 1e-3, np.zeros(6)
    # the hand's point 1 cm from the grabbed point, the mouse point on it: k (h - s), with its torque about x_com
    p = _pull_vector(g=[0.0, 0.01, 0.0], h=[0.0, 0.01, 0.0])
    assert not pull_wrench(p, *frame, dt, w)
    np.testing.assert_allclose(w[:3], [0.0, MOUSE_STIFFNESS * 0.01, 0.0], rtol=1e-12)
    assert not w[3:].any()  # applied at the centre of mass itself
    # the hand's point 2 m away (after a long pull): the spring is scaled back onto F_max
    p = _pull_vector(g=[2.0, 0.0, 0.0], h=[2.0, 0.0, 0.0])
    pull_wrench(p, *frame, dt, w)
    assert np.linalg.norm(w[:3]) == pytest.approx(MAX_MOUSE_FORCE_N, rel=1e-12)
    # the mouse point jumps 0.5 m: the hand's point walks v_h dt a step toward it, never more
    p = _pull_vector(g=[0.0, 0.0, 0.5], h=[0.0, 0.0, 0.0])
    for n in range(1, 11):
        pull_wrench(p, *frame, dt, w)
        assert p[15] == pytest.approx(n * MOUSE_SPEED * dt, rel=1e-9)
    # a grabbed point moving at v: the damper -c v (the spring unstretched)
    p = _pull_vector(g=[0.0, 0.0, 0.0], h=[0.0, 0.0, 0.0])
    p[9:12] = [-0.1 * dt, 0.0, 0.0]  # a step ago it was 0.1 m/s * dt behind
    pull_wrench(p, *frame, dt, w)
    np.testing.assert_allclose(w[:3], [-MOUSE_DAMPING * 0.1, 0.0, 0.0], rtol=1e-9)
    # the mouse let go with the hand at its last point: the hand lets go after the settle time, to the step
    p = _pull_vector(g=[0.0, 0.0, 0.0], h=[0.0, 0.0, 0.0])
    p[17:19] = 1.0, 0.1
    steps = 0
    while not pull_wrench(p, *frame, dt, w):
        steps += 1
        assert steps < 1000
    assert steps == round(0.1 / dt) - 1 and not w.any()


def test_the_mouse_pull_through_the_viewer_is_counted_in_f_ext():
    sim = PandaSim("free", seed=0)
    sim.command(None, None, mode="kinesthetic")
    viewer, pert = _viewer(sim)
    body = sim._h.body
    # a small pull: the hand's point at the grabbed point, its first step v_h dt toward the mouse, the arm at rest
    _grab(viewer, pert, body, np.array([0.0, 0.002, 0.0]))
    viewer.apply_perturbation()
    assert sim.perturbation[0] == body
    sim.step(1)
    expected = np.array([0.0, MOUSE_STIFFNESS * MOUSE_SPEED * sim.model.opt.timestep, 0.0])
    np.testing.assert_allclose(sim.perturbation[1][:3], expected, rtol=1e-6)
    np.testing.assert_allclose(sim.state().f_ext, expected, atol=1e-9)
    viewer.apply_perturbation()  # the next sync shows what the plant applied
    np.testing.assert_allclose(viewer.wrench, sim.perturbation[1], rtol=0, atol=0)
    viewer.release()
    assert sim.perturbation[0] == 0 and not sim.data.xfrc_applied.any()


def test_the_mouse_speed_bound_is_the_envelopes_limit():
    """The bound's closed form: a pull of at most F_max against the mouse's damper c alone cannot drive the grabbed
    point faster than F_max / c; that is 0.8 of the TCP speed limit the simulated arm enforces, which is the
    envelope's for every robot; and the hand's point walks slower than the capped pull drags a kinesthetic arm
    (against both dampers), so the arm keeps up with it."""
    from services.plant.envelope import ENVELOPES

    assert {e.max_tcp_speed for e in ENVELOPES.values()} == {TCP_SPEED_LIMIT}
    assert MOUSE_SPEED < MAX_MOUSE_FORCE_N / (MOUSE_DAMPING + SimConfig().kinesthetic_damping)
    assert MAX_MOUSE_FORCE_N / MOUSE_DAMPING == pytest.approx(0.8 * TCP_SPEED_LIMIT, rel=1e-12)


@pytest.mark.parametrize("mode", ["kinesthetic", "impedance_k0"])
def test_a_mouse_jump_of_half_a_metre_in_one_frame_moves_the_arm_there_under_the_speed_limit(mode):
    """Issue #25: on a busy machine the viewer draws a frame a second late, in which the robot's clock may advance a
    single tick, and the mouse point jumps a long way at once; before, the mouse's force (up to 30 N, computed at the
    frame and held) took the TCP over the envelope's 0.5 m/s limit. Now the mouse jumps 0.5 m in one frame and lets
    go at the next: measured in robot time, the TCP stays under the limit and the grabbed point is moved to where
    the mouse let go, and then let go of. In kinesthetic mode (how a person teaches) and in impedance mode at zero
    stiffness (nothing of the arm's resists: only the mouse's damper bounds it)."""
    sim = PandaSim("free", seed=0)
    x0 = sim.state().tcp_pos
    if mode == "kinesthetic":
        sim.command(None, None, mode="kinesthetic")
    else:
        sim.command(x0, np.zeros(3))
    viewer, pert = _viewer(sim)
    body = sim._h.body
    jump = np.array([0.0, 0.48, -0.14])  # 0.5 m sideways and down, inside the arm's reach
    _grab(viewer, pert, body, jump)
    goal = np.array(pert.refselpos)
    viewer.apply_perturbation()
    sim.step(10)  # one tick of the plant
    pert.active = 0  # the mouse lets go at the next frame
    viewer.apply_perturbation()
    dt = sim.model.opt.timestep
    tcp, point = [], [sim.data.xpos[body].copy()]
    bound = int((np.linalg.norm(jump) / MOUSE_SPEED + MOUSE_SETTLE_S) / dt) + 10
    for _ in range(bound):
        sim.step(1)
        tcp.append(float(np.linalg.norm(sim.state().twist[:3])))
        point.append(sim.data.xpos[body].copy())
        if not sim.perturbation[0]:
            break
    assert not sim.perturbation[0], "the hand did not let go"
    grabbed = np.linalg.norm(np.diff(point, axis=0), axis=1) / dt
    assert max(grabbed) <= MAX_MOUSE_FORCE_N / MOUSE_DAMPING * (1 + 1e-6), max(grabbed)
    assert max(tcp) < TCP_SPEED_LIMIT, max(tcp)
    assert np.linalg.norm(point[-1] - goal) < 0.02, np.linalg.norm(point[-1] - goal)  # the whole drag


def test_a_holding_arm_is_not_pulled_and_the_drag_goes_on_from_where_the_arm_is():
    sim = PandaSim("free", seed=0)
    viewer, pert = _viewer(sim)
    body = sim._h.body
    _grab(viewer, pert, body, np.array([0.0, 0.3, 0.0]))  # the mouse went on while the plant held
    viewer.hold_mouse = True
    viewer.apply_perturbation()
    assert not np.any(viewer.wrench)
    sim.step(1)
    viewer.hold_mouse = False  # the hold ends: the spring was re-anchored at the link, nothing jumps
    viewer.apply_perturbation()
    sim.step(1)
    assert np.linalg.norm(sim.perturbation[1][:3]) < 1e-6
    pert.refselpos[:] = pert.refselpos + [0.0, 0.001, 0.0]  # and the next mouse motion pulls a little
    viewer.apply_perturbation()
    sim.step(1)
    assert 0.0 < np.linalg.norm(sim.perturbation[1][:3]) < 1.0


def test_hand_config_is_validated():
    from ilosa.errors import ConfigError

    with pytest.raises(ConfigError, match="max_hand_force"):
        SimConfig(max_hand_force=0.0)
    with pytest.raises(ConfigError, match="hand_damping_ratio_min"):
        SimConfig(hand_damping_ratio_min=-1.0)
