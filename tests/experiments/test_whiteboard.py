"""Whiteboard experiments: a reduced session through the in-process harness satisfies the physics of the task.

One session (demonstration, corrections toward the board, a clean round) is run once per module and
shared: the demonstrated loop repeats (consistency within a few mm), the corrections make the eraser
wipe (normal force above the wipe force, most of the wanted cells wiped), the null-space policy keeps
the joints cyclic (the same seed giving the same metrics is shown by ``test_whiteboard_processes.py``,
whose processes run this seed again); the teacher's and the analysis' pieces are
checked on their own.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ilosa.errors import ConfigError
from services.experiments.registry import experiment, make_teacher
from services.experiments.whiteboard import analysis as wb
from services.experiments.whiteboard import report as wb_report
from services.experiments.whiteboard.loop import loop_cells, loop_points
from services.experiments.whiteboard.teacher import WhiteboardTeacherConfig

from .sessions import WHITEBOARD_SEED, run_in_process

pytestmark = pytest.mark.xdist_group("whiteboard")  # one worker runs the shared session once


@pytest.fixture(scope="module")
def session(whiteboard_session):
    return whiteboard_session


def test_loops_repeat_and_wipe(session):
    res, rec, m = session
    assert res.teacher.finished and res.teacher.success
    assert m["success"] and m["loops"] >= wb.COMPARED_LOOPS + 1
    assert 10.0 < m["demo_time_s"] < 25.0  # approach + 2¼ loops of about 0.6 m at 0.1 m/s
    assert m["consistency_m"] < 0.005  # the loops lie on top of each other (paper: 3-4 mm)
    assert m["feedback_messages"] >= 1 and m["feedback_time_s"] > 0  # the demonstration cannot show the force
    assert m["normal_force_mean_N"] > 1.0  # the corrected attractor lies behind the board
    assert m["coverage_final"] > 0.8
    assert m["joint_drift_rad"] < 0.05  # the null-space policy keeps the configuration cyclic
    json.dumps(m)  # JSON-able


def test_corrections_press_into_the_board(session):
    """The replayed policy pushes into the board on the loop, as the corrections taught it."""
    res, rec, m = session
    policy, demo = wb_report.replay_policy(experiment("whiteboard").spec.policy_config, rec)
    assert policy.size == res.session.policy.size
    plan = wb.plan_of(rec)
    pts = loop_points(plan["loop_center"], plan["loop_half"], plan["loop_corner"], 0.0, 1, 1.0, 0.02)
    P = np.c_[np.full(len(pts), float(np.median(demo[-50:, 0]))), pts]
    ours = policy.query_batch(P)
    theirs = res.session.policy.query_batch(P)
    np.testing.assert_allclose(ours.attractor, theirs.attractor, atol=1e-9)
    assert np.median(ours.attractor_distance[:, 0]) > 0.002  # the attractor lies behind the surface


def test_summary_and_report(session, tmp_path):
    _, rec, m = session
    s = experiment("whiteboard").summarise([m])
    assert s["runs"] == 1 and s["consistency_m"]["mean"] == pytest.approx(m["consistency_m"])
    md = experiment("whiteboard").report(s, [m], tmp_path, [rec])
    assert "0.003" in md and "98.54" in md  # the paper's numbers beside ours
    for f in ("whiteboard_loops.png", "whiteboard_field.png", "whiteboard_joints.png"):
        assert (tmp_path / f).stat().st_size > 1000


@pytest.mark.slow
def test_nullspace_off_drifts_more(session):
    _, _, on = session
    _, _, off = run_in_process("whiteboard-nullspace-off", seed=WHITEBOARD_SEED, max_time_s=400.0)
    assert off["loops"] >= on["loops"]
    assert off["joint_drift_rad"] > 2 * on["joint_drift_rad"]


def test_loop_geometry():
    pts = loop_points((0.0, 0.4), (0.12, 0.08), 0.03, 135.0, 1, 1.0)
    ang = np.unwrap(np.arctan2(pts[:, 1] - 0.4, pts[:, 0]))
    assert np.all(np.diff(ang) >= 0)  # convex and traversed one way: the angle indexes the loop
    assert ang[-1] - ang[0] == pytest.approx(2 * np.pi, abs=0.02)
    cells = loop_cells((0.0, 0.4), (0.12, 0.08), 0.03, (-0.2, 0.25), 0.02, (20, 15))
    assert 25 < len(cells) < 50 and all(0 <= i < 20 and 0 <= j < 15 for i, j in cells)


def test_teacher_config_is_validated():
    with pytest.raises(ConfigError):
        WhiteboardTeacherConfig(loop_direction=0)
    with pytest.raises(ConfigError):
        WhiteboardTeacherConfig(loop_half=(0.02, 0.08))
    with pytest.raises(ConfigError, match="whiteboard"):
        make_teacher("whiteboard", {"goal": None}, {})


def test_consistency_is_the_worst_pair():
    a = np.zeros((10, 3))
    b = a + [0.0, 0.003, 0.0]
    c = a + [0.0, 0.0, -0.004]
    assert wb._worst_pair([a, b, c]) == pytest.approx(0.005)
    assert math.isnan(wb._worst_pair([a]))
