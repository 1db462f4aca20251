"""The compiled control step calls MuJoCo's C functions directly: they must give the Python bindings' bits.

Oracle: MuJoCo's own Python bindings (``mujoco.mj_jacSite``, ``mj_solveM``, ``mju_mat2Quat``, ``mju_subQuat``,
``mju_rotVecQuat``) on the same ``MjData``, and the law's compiled ``control_step`` fed with their results;
compared with ``np.array_equal`` (bit for bit), at a pose reached by a hand-held, rotated, moving arm.
"""

from __future__ import annotations

import mujoco
import numpy as np

from sim_bridge import PandaSim
from sim_bridge.control_kernel import HAND_CAPPED, plant_control
from sim_bridge.controller import control_step


def _moving_arm() -> PandaSim:
    sim = PandaSim("free", seed=0)
    st = sim.state()
    target = st.tcp_pos + [0.04, -0.03, 0.02]
    assert sim.command(target, [600.0, 400.0, 800.0], attractor_quat=[0.96, 0.1, -0.2, 0.15],
                       rotational_stiffness=[20.0, 30.0, 40.0])
    assert sim.set_hand(target + 0.01)
    sim.step(80)  # mid-motion: nonzero twist, rotation error and hand force
    return sim


def test_the_compiled_step_has_the_bindings_bits():
    sim = _moving_arm()
    m, d, h = sim.model, sim.data, sim._h
    nv = m.nv
    # the oracle: the bindings' calls, then the law on their results
    jac = np.zeros((6, nv))
    mujoco.mj_jacSite(m, d, jac[:3], jac[3:], h.site)
    x = np.zeros((6, nv))
    mujoco.mj_solveM(m, d, x, jac)
    quat, dquat, err = np.zeros(4), np.zeros(3), np.zeros(6)
    mujoco.mju_mat2Quat(quat, d.site_xmat[h.site].copy())
    cmd = sim._cmd_vec
    mujoco.mju_subQuat(dquat, cmd[-4:].copy(), quat)
    mujoco.mju_rotVecQuat(err[3:], dquat, quat)
    assert np.abs(err[3:]).max() > 1e-3  # a real rotation error
    twist, wrench, tau0, jtf, tau = np.zeros(6), np.zeros(6), np.zeros(nv), np.zeros(nv), np.zeros(7)
    ctrl = d.ctrl.copy()
    assert control_step(jac, x, err, twist, wrench, tau0, tau, jtf, cmd[:-4].copy(), sim._idx, d.qpos.copy(),
                        d.qvel.copy(), d.qfrc_bias.copy(), ctrl, d.site_xpos[h.site].copy(),
                        sim._ws.copy()) == 0.0  # the law's scratch as the plant left it (its warm start)
    d.ctrl[:] = 0.0
    d.xfrc_applied[:] = 0.0
    assert plant_control(sim._ints, sim._buf, cmd, True) == 0.0
    assert np.array_equal(sim._jac, jac) and np.array_equal(sim._x, x)
    assert np.array_equal(sim._err, err) and np.array_equal(sim._twist, twist)
    assert np.array_equal(d.ctrl, ctrl) and np.array_equal(sim._tau_buf, tau)
    # the hand's wrench at the TCP body's centre of mass: f = k (target - p) - c v, torque (p - x_com) x f
    target, k, c = sim._hand
    p = d.site_xpos[h.site]
    f = k * (target - p) - c * twist[:3]
    assert np.allclose(d.xfrc_applied[h.body, :3], f, rtol=1e-12, atol=1e-12)
    assert np.allclose(d.xfrc_applied[h.body, 3:], np.cross(p - d.xipos[h.body], f), rtol=1e-12, atol=1e-12)


def test_a_hand_over_its_cap_is_left_to_the_caller():
    sim = _moving_arm()
    d, body = sim.data, sim._h.body
    assert sim.set_hand(sim.state().tcp_pos + [0.5, 0.0, 0.0], stiffness=2000.0, damping=200.0)  # ~1000 N
    d.xfrc_applied[:] = 0.0
    assert plant_control(sim._ints, sim._buf, sim._cmd_vec, True) == HAND_CAPPED
    assert not d.xfrc_applied[body].any()
    capped = sim.hand_force_capped
    sim.step(1)  # the plant scales it back onto max_hand_force
    assert sim.hand_force_capped == capped + 1
    assert abs(np.linalg.norm(d.xfrc_applied[body, :3]) - sim.config.max_hand_force) < 1e-9


def test_the_whiteboards_compiled_readout_is_the_bindings_contact_force():
    """Pressed against the board: each step's tip-board normal force and contact point, read by the compiled
    readout, equal the bindings' ``mj_contactForce`` summed over ``data.contact`` on the same ``MjData``."""
    sim = PandaSim("whiteboard", seed=0)
    m, d, scene = sim.model, sim.data, sim._scene
    target = sim.state().tcp_pos + [0.08, 0.0, 0.0]
    assert sim.command(target, [600.0, 600.0, 600.0])
    sim.step(600)  # in contact by now
    pairs = {(scene.tip_geom, scene.board_geom), (scene.board_geom, scene.tip_geom)}
    f6, touched = np.zeros(6), 0
    for _ in range(25):  # the plant's own step, the oracle between mj_step2 and the readout
        sim._control()
        mujoco.mj_step2(m, d)
        total, point = 0.0, None
        for i in range(d.ncon):
            if tuple(d.contact.geom[i]) in pairs:
                mujoco.mj_contactForce(m, d, i, f6)
                total += float(f6[0])
                point = d.contact.pos[i].copy()
        slot = scene.k % scene.window
        scene.after_step(m, d)
        assert scene.forces[slot] == total
        assert (point is None and scene.contact_point is None) or np.array_equal(scene.contact_point, point)
        touched += point is not None
        mujoco.mj_step1(m, d)
    assert touched == 25 and scene.normal_force() > scene.config.wipe_force
    assert scene.wiped.any()


def test_the_warm_started_law_is_the_cold_law_to_round_off():
    """The plant's law starts each step's eigendecomposition from the last step's eigenvectors; the wrench must be
    the one of a cold start (``CartesianImpedance``, identity start every call) to round-off, every step of a
    run through impedance, hand, kinesthetic (three zero stiffnesses: degenerate zero modes) and hold."""
    from sim_bridge.controller import CartesianImpedance

    sim = _moving_arm()
    cold = CartesianImpedance(sim.config.damping_ratio)
    v = {k: getattr(sim, k) for k in ("_jac", "_x", "_err", "_twist")}
    worst = 0.0
    for phase in range(3):
        if phase == 1:
            assert sim.command(None, None, mode="kinesthetic")
        if phase == 2:
            sim.set_hand(None)
            sim.hold()
        for _ in range(100):
            sim.step(1)
            cmd = sim._cmd_vec
            d_extra = cmd[16:22] if cmd[22] else None
            f = cold.wrench(v["_jac"], v["_x"], v["_err"], v["_twist"], cmd[10:16], d_extra, sim_tau0(sim))
            warm = control_kernel_wrench(sim)
            worst = max(worst, float(np.abs(f - warm).max() / max(1.0, np.abs(f).max())))
    assert sim._ws[-1] > 1  # warm starts happened
    assert worst < 1e-11


def sim_tau0(sim: PandaSim) -> np.ndarray:
    from sim_bridge.control_kernel import views

    return views(sim._buf, sim.model.nv)["tau0"].copy()


def control_kernel_wrench(sim: PandaSim) -> np.ndarray:
    from sim_bridge.control_kernel import views

    return views(sim._buf, sim.model.nv)["wrench"].copy()
