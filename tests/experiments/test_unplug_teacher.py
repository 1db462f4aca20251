"""The scripted teacher acts like a person, from what a person can see only."""

import numpy as np
import pytest

from ilosa.errors import ConfigError
from services.experiments.teacher import polyline_point
from services.experiments.unplug.teacher import UnplugTeacherConfig, UnplugTeacher

SCENE = {"goal": [0.5, 0.2, 0.3], "socket_axis": [0.0, 0.0, 1.0]}
START = np.array([0.5, -0.1, 0.1])


def obs(t, pos, vel=(0, 0, 0), seated=True):
    return {"t": t, "tcp_pos": np.asarray(pos, float), "twist": np.r_[vel, 0, 0, 0], "task": {"plug_seated": seated}}


def test_polyline_point_walks_the_arc_length():
    pts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.0]])
    np.testing.assert_allclose(polyline_point(pts, 0.5)[0], [0.5, 0, 0])
    np.testing.assert_allclose(polyline_point(pts, 1.5)[0], [1, 0.5, 0])
    p, end = polyline_point(pts, 5.0)
    assert end and np.allclose(p, [1, 1, 0])


def run_demo(teacher, dt=0.01):
    """Step the teacher through its demonstration with the TCP following the hand exactly."""
    t, x, events, targets = 0.0, START.copy(), [], []
    for _ in range(3000):
        a = teacher.step(obs(t, x))
        events.append(a.event)
        if a.hand.active:
            targets.append(np.asarray(a.hand.target))
            x = np.asarray(a.hand.target)
        if a.event == "train":
            return events, np.asarray(targets), t
        t += dt
    raise AssertionError("the demonstration never ended")


def test_demonstration_pulls_along_the_socket_axis_then_reaches_the_goal():
    teacher = UnplugTeacher(SCENE)
    events, targets, t_end = run_demo(teacher)
    assert events[0] == "record"
    cfg = UnplugTeacherConfig()
    first_moves = targets[1:20] - START
    assert np.allclose(first_moves[:, :2], 0.0) and np.all(first_moves[:, 2] >= 0)  # straight up the axis
    np.testing.assert_allclose(targets[-1], SCENE["goal"])
    assert t_end > cfg.dwell_s


def test_pushes_along_the_axis_when_the_plug_stays_in_and_toward_the_goal_when_stuck_short():
    teacher = UnplugTeacher(SCENE)
    _, _, t = run_demo(teacher)
    acts = []
    for _ in range(200):
        t += 0.01
        acts.append(teacher.step(obs(t, START, seated=True)))
    assert "execute" in [a.event for a in acts]
    pulls = [np.asarray(a.feedback) for a in acts if np.any(a.feedback)]
    assert pulls, "a stuck plug must draw a correction"
    cfg = UnplugTeacherConfig()
    for p in pulls:
        np.testing.assert_allclose(p, [0, 0, cfg.pull_deflection * cfg.device_scale])
    times = [a for a in acts if np.any(a.feedback)]
    assert len(times) <= 200 * 0.01 * cfg.feedback_hz + 1  # no faster than the device rate
    short = np.array([0.5, 0.1, 0.3])  # plug out, stopped 10 cm short of the goal
    pushes, t_short = [], t
    for _ in range(200):
        t += 0.01
        a = teacher.step(obs(t, short, seated=False))
        if np.any(a.feedback) and t - t_short > cfg.reaction_s + 1e-9:  # what it saw before that was the old pose
            pushes.append((t, np.asarray(a.feedback)))
    assert pushes
    d = np.asarray(SCENE["goal"]) - short
    for _, p in pushes:
        np.testing.assert_allclose(p / np.linalg.norm(p), d / np.linalg.norm(d), atol=1e-12)
    first_burst = [p for tp, p in pushes if tp - pushes[0][0] < cfg.patience_s]
    np.testing.assert_allclose(np.sum(first_burst, axis=0), cfg.nudge_gain * d, rtol=1e-9)
    assert len(first_burst) <= cfg.burst_messages



def test_steps_in_when_the_arm_drifts_away_from_the_goal_without_stopping():
    """An arm that came within 1 cm and creeps off at 2 cm/s (faster than 'stuck') gets pushed back."""
    cfg = UnplugTeacherConfig()
    teacher = UnplugTeacher(SCENE)
    _, _, t = run_demo(teacher)
    goal = np.asarray(SCENE["goal"])
    away = np.array([-1.0, 0.0, 0.0])
    x = goal + np.array([0.0, -0.01, 0.0])
    pushes, dist_at_first = [], None
    for _ in range(600):
        t += 0.01
        x = x + away * 0.02 * 0.01
        a = teacher.step(obs(t, x, vel=away * 0.02, seated=False))
        if np.any(a.feedback):
            if dist_at_first is None:
                dist_at_first = float(np.linalg.norm(x - goal))
            pushes.append(np.asarray(a.feedback))
    assert pushes, "a person does not watch the arm wander off"
    assert dist_at_first > cfg.leave_distance  # not before it has drifted clearly away
    assert all(float(p @ away) < 0 for p in pushes)  # back toward the goal
    still = UnplugTeacher(SCENE, UnplugTeacherConfig(leave_distance=10.0))  # someone who only helps a stopped arm
    _, _, t = run_demo(still)
    x = goal + np.array([0.0, -0.01, 0.0])
    for _ in range(600):
        t += 0.01
        x = x + away * 0.02 * 0.01
        assert not np.any(still.step(obs(t, x, vel=away * 0.02, seated=False)).feedback)

def test_marks_the_goal_once_and_finishes_after_a_clean_round():
    teacher = UnplugTeacher(SCENE)
    _, _, t = run_demo(teacher)
    goal = np.asarray(SCENE["goal"])
    events, notes = [], []
    for _ in range(5000):
        t += 0.01
        a = teacher.step(obs(t, goal, seated=False))
        events.append(a.event)
        notes.append(a.note)
        if teacher.finished:
            break
    assert teacher.finished and teacher.success
    assert events.count("goal") == 1
    assert teacher.rounds[-1].success and not teacher.rounds[-1].feedback
    assert "session_finished" in notes


def _session_that_stops_short_after_the_label(config, short_m, limit=8000):
    """Round 1: the plug sticks until pulled, then the arm is at the goal (labelled there); later rounds the
    arm comes to rest ``short_m`` [m] from the goal. Returns the teacher and the feedback of rounds >= 2."""
    teacher = UnplugTeacher(SCENE, config)
    _, _, t = run_demo(teacher)
    goal = np.asarray(SCENE["goal"])
    rest = goal + np.array([short_m, 0.0, 0.0])
    pulled, later = False, []
    for _ in range(limit):
        t += 0.01
        if teacher.round <= 1:
            pulled = pulled or (teacher.phase == "executing" and bool(teacher.round_messages))
            a = teacher.step(obs(t, goal if pulled else START, seated=not pulled))
        else:
            a = teacher.step(obs(t, rest, seated=False))
            if np.any(a.feedback):
                later.append(np.asarray(a.feedback))
        if teacher.finished:
            break
    return teacher, later


def test_an_arm_at_rest_within_the_tolerance_after_the_label_is_left_alone():
    """Once the goal is labelled, an arm that stops 1.5 cm off (inside the 3 cm task tolerance) is done: no
    correction, the round is clean and ends the session; a stricter person would have nudged it."""
    teacher, later = _session_that_stops_short_after_the_label(UnplugTeacherConfig(), 0.015)
    assert teacher.rounds[0].feedback and teacher.goal_marked
    assert later == [] and teacher.finished and teacher.success and len(teacher.rounds) == 2
    assert teacher.rounds[-1].goal_error_seen == pytest.approx(0.015)
    strict, later = _session_that_stops_short_after_the_label(UnplugTeacherConfig(accept_radius=0.005), 0.015)
    assert later, "a person content only within 5 mm corrects an arm 15 mm off"
    assert all(float(p[0]) < 0 for p in later)  # back toward the goal
    outside, later = _session_that_stops_short_after_the_label(UnplugTeacherConfig(), 0.04)
    assert later, "an arm outside the task's tolerance is still corrected"


def test_gives_up_after_the_round_limit():
    teacher = UnplugTeacher(SCENE, UnplugTeacherConfig(max_rounds=2, round_timeout_s=1.0))
    _, _, t = run_demo(teacher)
    for _ in range(2000):
        t += 0.01
        teacher.step(obs(t, START, seated=True))
        if teacher.finished:
            break
    assert teacher.finished and not teacher.success and len(teacher.rounds) == 2


def test_config_is_validated():
    with pytest.raises(ConfigError, match="pull_deflection"):
        UnplugTeacherConfig(pull_deflection=1.5)
    with pytest.raises(ConfigError, match="goal"):
        UnplugTeacher({"socket_axis": [0, 0, 1]})
    with pytest.raises(ConfigError, match="accept_radius"):
        UnplugTeacherConfig(accept_radius=0.0)
