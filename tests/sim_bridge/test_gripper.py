"""The Franka Hand's actuated fingers (sim_bridge.gripper) against closed forms: the stroke, the speed limit
(0.05 m/s a finger: 0.8 s to close 8 cm), the grasp force a stalled finger presses with, and a block lifted by
it; the other scenes have no fingers at all (their models are what they were)."""

import mujoco
import numpy as np
import pytest

from sim_bridge import SCENES, PandaSim, SimPlant
from sim_bridge.gripper import (GRASP_FORCE, INTEGRAL_GAIN, MAX_FINGER_SPEED, MAX_FORCE, MAX_WIDTH, POSITION_GAIN,
                                VELOCITY_GAIN, finger_force)


def test_scenes_without_a_gripper_have_no_finger_joints_or_actuators():
    for name in SCENES:
        sim = PandaSim(name)
        joints = [sim.model.joint(j).name for j in range(sim.model.njnt)]
        if name == "pick":
            assert sim.fingers is not None and sim.model.nu == 9
            continue
        assert sim.fingers is None and sim.model.nu == 7, name
        assert not [j for j in joints if j.startswith("finger")], name
        assert sim.state().gripper_width is None and "gripper_width" not in SimPlant(name).reading()


def test_the_servo_law_is_the_documented_closed_form():
    dt = 0.001
    # far from the target the speed command saturates at v_max; a stalled finger's integral climbs to F
    f, i = finger_force(0.0, 0.02, 0.0, 0.05, 40.0, 0.0, dt)
    assert i == pytest.approx(-INTEGRAL_GAIN * 0.05 * dt) and f == pytest.approx(-VELOCITY_GAIN * 0.05 + i)
    for _ in range(int(40.0 / (INTEGRAL_GAIN * 0.05 * dt)) + 1):
        f, i = finger_force(0.0, 0.02, 0.0, 0.05, 40.0, i, dt)
    assert i == -40.0 and f == -40.0
    # at v_max toward a far target: no error, no force change
    assert finger_force(0.08, 0.0, 0.05, 0.05, 40.0, 0.0, dt) == (0.0, 0.0)
    # near the target: c e + I with e = k_s (w*/2 − s) − ṡ, unsaturated
    s, v = 0.0199, 0.001
    e = POSITION_GAIN * (0.02 - s) - v
    f, i = finger_force(0.04, s, v, 0.05, 40.0, 1.0, dt)
    assert i == pytest.approx(1.0 + INTEGRAL_GAIN * e * dt) and f == pytest.approx(VELOCITY_GAIN * e + i)


def _closing(sim, target, n):
    sim.set_gripper(target)
    widths = []
    for _ in range(n):
        sim.step(1)
        widths.append(sim.fingers.width(sim.data))
    return np.array(widths)


def test_stroke_and_speed_limit_in_robot_time():
    sim = PandaSim("pick")
    sim.command(sim.state().tcp_pos + [0.0, 0.0, 0.05], [600.0] * 3)  # up, clear of the block
    sim.step(500)
    assert sim.state().gripper_width == pytest.approx(MAX_WIDTH, abs=1e-4)
    dt = sim.config.timestep
    w = _closing(sim, 0.0, 1500)
    rate = np.diff(w) / dt
    assert rate.min() >= -2 * MAX_FINGER_SPEED * 1.02  # both fingers at most 0.05 m/s
    t_closed = (np.argmax(w < 1e-3) + 1) * dt
    # 0.04 m a finger at 0.05 m/s is 0.8 s, plus the ~20 ms to reach the speed and the slow final approach
    assert 0.8 <= t_closed <= 0.9, t_closed
    assert 0.0 <= w[-1] < 2e-4
    w = _closing(sim, 0.2, 1500)  # a target over the stroke is the stroke
    assert w[-1] == pytest.approx(MAX_WIDTH, abs=2e-4) and w.max() <= MAX_WIDTH


def test_a_stalled_finger_presses_with_the_grasp_force_and_no_more_than_the_limit():
    sim = PandaSim("pick")
    sim.command(sim.state().tcp_pos + [0.1, 0.0, -0.095], [1500.0] * 3)  # down round the block at A
    sim.step(3000)
    sim.set_gripper(0.0)
    sim.step(1500)
    m, d = sim.model, sim.data
    pad = m.geom("finger_left_pad").id
    block = m.geom("block_geom").id
    normal = 0.0
    f6 = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        if {int(c.geom1), int(c.geom2)} == {pad, block}:
            mujoco.mj_contactForce(m, d, i, f6)
            normal += f6[0]
    assert sim.state().gripper_width == pytest.approx(0.04, abs=2e-3)  # the block's edge
    assert normal == pytest.approx(GRASP_FORCE, rel=0.05)
    sim.set_gripper(0.0, force=1e4)
    sim.step(5)
    assert np.all(np.abs(d.ctrl[sim.fingers.h.actuators]) <= MAX_FORCE)
    assert not sim.set_gripper(float("nan")) and not sim.set_gripper(-0.01)


def test_the_hand_lifts_carries_and_places_the_block():
    p = SimPlant("pick")
    info = p.info
    a, b = np.array(info["block_start"]), np.array(info["goal"])

    def go(target, seconds, grasp=None):
        cmd = {"attractor": np.asarray(target, dtype=float), "stiffness": np.full(3, 1500.0), "attractor_quat": None,
               "nullspace_q": None, "nullspace_stiffness": 5.0, "mode": "impedance"}
        if grasp is not None:
            cmd.update(gripper_width=0.04 if grasp else 0.08, gripper_grasp=grasp)
        for _ in range(int(round(seconds / 0.01))):
            p.command(cmd)
            p.advance(0.01)
        return p.reading()

    go([a[0] - 0.05, a[1], 0.025], 1.5)
    go([a[0], a[1], 0.025], 1.5)
    r = go([a[0], a[1], 0.025], 1.0, grasp=True)
    assert r["gripper_width"] == pytest.approx(0.04, abs=2e-3)
    r = go([a[0], a[1], 0.12], 2.0, grasp=True)
    assert r["task"]["held"] and r["task"]["block_pos"][2] > 0.08
    go([b[0], b[1], 0.12], 3.0, grasp=True)
    go([b[0], b[1], 0.027], 2.0, grasp=True)
    r = go([b[0], b[1], 0.027], 1.0, grasp=False)
    r = go([b[0], b[1], 0.12], 2.0, grasp=False)
    assert r["task"]["placed"] and not r["task"]["held"]
    assert np.linalg.norm(np.subtract(r["task"]["block_pos"][:2], b[:2])) < info["place_tolerance"]
