"""The tilted insertion (services/experiments/insert_tilt): the scene's geometry against its closed form, the
person's turn against the angle they see (geometry, no session), and the experiment's registration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ilosa.orientation import quat_mul, quat_to_mat, rotvec_to_quat
from services.experiments import registry
from services.experiments.insert_tilt import TILT_RAD, VARIANTS, analyse
from services.experiments.insert_tilt.teacher import TiltTeacher, TiltTeacherConfig
from sim_bridge import PandaSim, SimConfig

DOWN = np.array([0.0, 1.0, 0.0, 0.0])


def _scene():
    sim = PandaSim("insert", SimConfig(insert_tilt=TILT_RAD))
    return sim, sim._scene.info()


def test_the_tilted_socket_axis_and_goal_are_the_closed_form():
    sim, info = _scene()
    axis = np.array(info["socket_axis"])
    np.testing.assert_allclose(axis, [math.sin(TILT_RAD), 0.0, math.cos(TILT_RAD)], atol=1e-15)
    # the goal's tool axis (TCP z, from TCP to tip) points into the hole, along -axis
    np.testing.assert_allclose(quat_to_mat(np.array(info["goal_quat"]))[:, 2], -axis, atol=1e-12)
    np.testing.assert_allclose(np.array(info["goal"]) - np.array(info["socket_pos"]),
                               axis * (info["peg_reach"] - info["hole_depth"]), atol=1e-12)
    # the upright scene is unchanged by the new parameter's default
    up = PandaSim("insert")._scene.info()
    assert up["socket_axis"] == [0.0, 0.0, 1.0] and up["socket_tilt"] == 0.0


def _obs(t, tip, quat, depth=0.0, speed=0.0):
    return {"t": t, "tcp_pos": np.asarray(tip) + np.array([0.0, 0.0, 0.04]), "tcp_quat": quat,
            "twist": np.r_[speed, 0.0, 0.0, 0.0, 0.0, 0.0], "task": {"insertion_depth": depth, "peg_tip": list(tip)}}


def test_the_person_turns_an_upright_peg_toward_the_socket_axis_and_not_a_lined_up_one():
    _, info = _scene()
    axis = np.array(info["socket_axis"])
    cfg = TiltTeacherConfig(seed=3, vary=False)
    t = TiltTeacher(info, cfg)
    t.phase, t.phase_t = "executing", 0.0
    tip = np.array(info["socket_pos"]) + axis * 0.01  # just over the mouth
    rotations = []
    for k in range(60):  # 0.6 s of an upright peg held still over the mouth, seen reaction_s late
        a = t.step(_obs(0.01 * k, tip, DOWN))
        if any(a.rotation):
            rotations.append(np.array(a.rotation))
    assert rotations, "an upright peg 15 deg off the socket's axis must be turned"
    # the turn is about the axis that takes the peg's direction (down) onto -axis: base y, positive
    total = np.sum(rotations, axis=0)
    assert total[1] > 0 and abs(total[1]) > 5 * max(abs(total[0]), abs(total[2]))
    assert np.all(np.abs(np.array(rotations)) <= cfg.rotation_scale + 1e-12)  # one device message each
    lined = TiltTeacher(info, cfg)
    lined.phase, lined.phase_t = "executing", 0.0
    q = quat_mul(rotvec_to_quat([0.0, TILT_RAD, 0.0]), DOWN)
    assert not any(any(lined.step(_obs(0.01 * k, tip, q)).rotation) for k in range(60))


def test_the_experiment_is_registered_with_both_variants_and_analyses_rounds():
    exp = registry.experiment("insert_tilt")
    assert exp.spec.scene == "insert" and exp.spec.sim_config["insert_tilt"] == TILT_RAD
    assert exp.spec.task in registry.teachers() and set(VARIANTS.values()) == {"learned", "hold"}
    rounds = [{"round": 1, "feedback": True, "success": True, "ended": "inserted", "inserted": True, "depth_seen": 0.027,
               "max_depth": 0.028, "angle_deg": 2.0, "feedback_messages": 3, "rotation_messages": 12,
               "feedback_time_s": 1.0, "pushes": {"turn": 4}, "goal_marked": False},
              {"round": 2, "feedback": False, "success": True, "ended": "inserted", "inserted": True, "depth_seen": 0.028,
               "max_depth": 0.028, "angle_deg": 1.9, "feedback_messages": 0, "rotation_messages": 0,
               "feedback_time_s": 0.0, "pushes": {}, "goal_marked": False}]
    m = analyse(rounds)
    assert m["success"] and m["rounds_of_correction"] == 1 and m["rotation_messages"] == 12
    assert not analyse(rounds[:1])["success"]  # the last round had input: not verified
