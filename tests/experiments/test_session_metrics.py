"""Session metrics from a synthetic message stream, and the unplug task's success test on a synthetic
recording, against numbers worked out by hand."""

import math

import numpy as np
import pytest

from services.experiments.recording import Recording
from services.experiments.unplug.outcome import outcome
from ilosa.errors import SchemaError
from services.foxglove.channels import json_ready
from services.schemas import pack_plain, unpack_plain, validate
from services.session_metrics import SessionMetrics


def state(t, pos, seated=False, goal=(0.5, 0.0, 0.3)):
    return {"t": t, "tcp_pos": np.asarray(pos), "task": {"plug_seated": seated, "goal": list(goal)}}


def fb(t, v=(0.0, 0.0, 0.02)):
    return {"t": t, "translation": list(v)}


def ev(t, name, **detail):
    return {"t": t, "name": name, "detail": detail}


def test_demo_time_is_summed_over_demonstrations():
    m = SessionMetrics()
    m.feed("event", ev(1.0, "recording_started"))
    m.feed("event", ev(7.5, "recording_stopped"))
    m.feed("event", ev(10.0, "recording_started"))
    m.feed("event", ev(12.0, "recording_stopped"))
    assert m.result()["demo_time_s"] == pytest.approx(8.5)


def test_feedback_time_counts_continuous_pushes_plus_one_device_period():
    m = SessionMetrics(gap_s=0.2)
    for t in np.arange(0.0, 1.0, 0.05):  # one push of 20 messages at 20 Hz: 0.95 + 0.05 = 1.0 s
        m.feed("feedback", fb(float(t)))
    m.feed("feedback", fb(1.01, (0.0, 0.0, 0.0)))  # zero feedback is no input
    for t in (5.0, 5.05, 5.1):  # a second push: 0.1 + 0.05
        m.feed("feedback", fb(t))
    r = m.result()
    assert r["feedback_time_s"] == pytest.approx(1.15, abs=1e-9)
    assert r["feedback_messages"] == 23


def test_data_efficiency_from_policy_counters():
    m = SessionMetrics()
    assert math.isnan(m.result()["data_efficiency"])
    m.feed("policy_status", {"n_corrections": 40, "n_appended": 2, "n_points": 90})
    r = m.result()
    assert r["data_efficiency"] == pytest.approx(38 / 40)
    assert r["n_points"] == 90


def recording(states, events):
    """A recording of ``states`` (t, tcp_pos, plug seated) in the goal-(0.5, 0, 0.3) scene and teacher ``events``."""
    n = len(states)
    return Recording(np.array([s[0] for s in states]), np.array([s[1] for s in states], float).reshape(n, 3),
                     np.zeros((n, 6)), np.zeros((n, 7)),
                     [{"plug_seated": s[2], "goal": [0.5, 0.0, 0.3]} for s in states],
                     [(t, "teacher", "round_finished", d) for t, d in events])


def test_the_live_metrics_count_rounds_whatever_the_task():
    m = SessionMetrics()
    m.feed("state", state(1.0, (0.0, 0.0, 0.0), seated=True))
    m.feed("event", ev(2.0, "round_finished", round=1, feedback=True))
    m.feed("event", ev(3.0, "round_finished", round=2, feedback=False))
    m.feed("state", state(3.0, (0.9, 0.9, 0.9)))
    r = m.result()
    assert (r["rounds"], r["rounds_of_correction"]) == (2, 1)
    assert [d["round"] for d in r["round_details"]] == [1, 2] and r["session_time_s"] == pytest.approx(2.0)
    assert not {"goal_error_m", "plug_out", "success"} & set(r)  # no task's test in the live metrics


def test_the_live_metrics_of_a_task_with_lists_in_its_round_notes_cross_the_control_wire():
    """The logger answers ``logger/ctl/metrics`` with its result: a box or whiteboard teacher's round note holds
    the times of its feedback messages, two levels deeper than a ``map`` field may nest."""
    m = SessionMetrics()
    m.feed("event", ev(2.0, "round_finished", round=1, feedback=True, feedback_t=[1.5, 1.6, 1.7]))
    m.feed("feedback", {"t": 1.5, "translation": [0.01, 0.0, 0.0], "rotation": [0.0, 0.0, 0.0]})
    out = unpack_plain(pack_plain(json_ready(m.result())))
    assert out["round_details"] == [{"t": 2.0, "round": 1, "feedback": True, "feedback_t": [1.5, 1.6, 1.7]}]
    assert out["feedback_messages"] == 1 and out["rounds_of_correction"] == 1
    with pytest.raises(SchemaError, match="nested too deeply"):  # a map field keeps its own bound
        validate("metrics", {"v": 1, "seq": 0, "t": 0.0, "values": {"a": [{"b": [[1.0]]}]}})


def test_goal_error_is_taken_at_the_state_of_the_round_end():
    rec = recording([(1.0, (0.0, 0.0, 0.0), True), (2.0, (0.5, 0.0, 0.32), False), (3.0, (0.9, 0.9, 0.9), False)],
                    [(2.0, {"round": 1, "feedback": True}), (3.0, {"round": 2, "feedback": False}),
                     (3.5, {"round": 3, "feedback": False})])  # round 3 has no state: left out
    r = outcome(rec)
    assert [d["round"] for d in r["round_details"]] == [1, 2]
    assert r["round_details"][0]["goal_error_m"] == pytest.approx(0.02)
    assert r["round_details"][0]["success"] is True
    assert r["goal_error_m"] == pytest.approx(np.linalg.norm([0.4, 0.9, 0.6]))
    assert r["success"] is False  # the last round missed the goal


def test_success_needs_the_plug_out_and_a_round_without_feedback():
    seated = recording([(1.0, (0.5, 0.0, 0.3), True)], [(1.0, {"round": 1, "feedback": False})])
    assert outcome(seated)["success"] is False and outcome(seated)["plug_out"] is False
    out = recording([(1.0, (0.5, 0.0, 0.3), True), (2.0, (0.5, 0.0, 0.3), False)],
                    [(1.0, {"round": 1, "feedback": False}), (2.0, {"round": 2, "feedback": False})])
    assert outcome(out)["success"] is True
    corrected = recording([(2.0, (0.5, 0.0, 0.3), False)], [(2.0, {"round": 1, "feedback": True})])
    assert outcome(corrected)["success"] is False  # within the goal, but not a clean round
    assert math.isnan(outcome(recording([(1.0, (0, 0, 0), True)], []))["goal_error_m"])
