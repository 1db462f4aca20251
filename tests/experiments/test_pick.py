"""The pick experiment (issue #30): the scripted person's plan never retraces a position, and one seeded session
in process grasps, carries and places the block with the gripper the policy learned, judged by the analysis
from the recording."""

import numpy as np
import pytest

from ilosa import PolicyConfig
from services.experiments.pick import PICK_POLICY, analysis
from services.experiments.pick.teacher import PickTeacher, PickTeacherConfig
from services.experiments.registry import experiment

SCENE = {"block_start": [0.5, -0.12, 0.02], "goal": [0.5, 0.12, 0.02], "place_tolerance": 0.02}


def test_the_plan_comes_onto_a_level_and_leaves_b_level_and_presses_near_them():
    t = PickTeacher(SCENE, PickTeacherConfig())
    c = t.cfg
    t._plan(np.array([0.4, -0.12, 0.12]))
    p = t.path
    grasp, over = p[2], p[3]
    np.testing.assert_allclose(grasp, [0.5, -0.12, c.grasp_height])
    np.testing.assert_allclose(p[1], grasp - [c.rise, 0, 0])  # level onto A along +x
    np.testing.assert_allclose(over, grasp + [c.overrun, 0, 0])
    np.testing.assert_allclose(p[4][:2], over[:2])  # straight up off A
    np.testing.assert_allclose(p[7], [0.5, 0.12, c.place_height])
    np.testing.assert_allclose(p[6][:2], p[7][:2])  # straight down onto B
    np.testing.assert_allclose(p[8], p[7] + [c.rise, 0, 0])  # level off B
    lengths = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    (close, _), (open_, _) = t.keys
    assert close == pytest.approx(lengths[2] - c.press_lead) and open_ == pytest.approx(lengths[7] - c.release_lead)


def test_the_experiment_is_registered_with_its_scene_and_policy():
    spec = experiment("pick").spec
    assert spec.scene == "pick" and spec.task == "pick" and dict(spec.policy_config) == PICK_POLICY
    PolicyConfig.from_dict(PICK_POLICY)  # a valid configuration


@pytest.mark.slow
def test_one_session_in_process_places_the_block_with_the_learned_gripper():
    from services.experiments.inprocess import run_session
    from services.experiments.recording import from_trace

    res = run_session("pick", lambda info: PickTeacher(info, PickTeacherConfig(seed=0, variation=0.2)), seed=0,
                      max_time_s=150, policy_config=PolicyConfig.from_dict(PICK_POLICY))
    policy = res.session.policy
    assert policy.gripper is not None and policy.gripper.widths.min() < 0.05  # it learned a closed hand
    out = analysis.analyse(from_trace(res.trace), [r.to_dict() for r in res.teacher.rounds])
    assert res.teacher.success and out["success"] and out["place_error_m"] <= 0.02 and out["held_s"] > 2.0
