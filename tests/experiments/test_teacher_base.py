"""What every scripted teacher shares: the delayed view, device messages and bursts, the round log, the contract."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pytest

from ilosa.errors import ConfigError
from services.experiments.contract import Note, RoundRecord
from services.experiments.teacher import DelayedView, Teacher, TeacherAction


def brute_force_seen(history, t, delay):
    """The oracle: the newest observation at least ``delay`` old, else the oldest one kept."""
    old = [h for h in history if h[0] <= t - delay]
    return old[-1] if old else history[0]


@pytest.mark.parametrize("delay, memory", [(0.25, 0.0), (0.3, 0.2), (0.0, 0.0)])
def test_delayed_view_returns_what_was_seen_delay_ago(delay, memory):
    rng = np.random.default_rng(1)
    times = np.cumsum(rng.uniform(0.005, 0.03, 400))
    view, history = DelayedView(delay, memory), []
    for k, t in enumerate(times):
        history.append((t, k))
        assert view.see(t, k) == brute_force_seen(history, t, delay)
        # the memory reaches back delay + memory_s: its oldest entry is what was seen that long ago
        assert view.oldest == brute_force_seen(history, t, delay + memory)
    view.clear()
    assert len(view) == 0 and view.see(5.0, "x") == (5.0, "x")


@dataclass(frozen=True)
class Cfg:
    feedback_hz: float = 20.0
    device_scale: float = 0.04
    hand_stiffness: float = 800.0
    hand_damping: float = 40.0


@dataclass(frozen=True)
class Round(RoundRecord):
    seen_m: float


class Person(Teacher):
    Config = Cfg
    task = "person-test"


def test_device_messages_leave_at_most_one_per_period_and_are_logged():
    p = Person(Cfg())
    p.queue_burst([(0.01, 0.0, 0.0)] * 3)
    sent = []
    for t in np.arange(0.0, 0.3, 0.01):  # 100 Hz observations, a 20 Hz device
        a = p.send_queued(float(t))
        if a is not None:
            sent.append((round(float(t), 3), a.feedback))
    assert [s[0] for s in sent] == [0.0, 0.05, 0.1] and all(f == (0.01, 0.0, 0.0) for _, f in sent)
    assert [m[0] for m in p.round_messages] == pytest.approx([0.0, 0.05, 0.1]) and not p.burst
    assert p.send_queued(0.5) is None  # nothing queued: nothing sent
    h = p.hand(np.array([0.1, 0.2, 0.3]))
    assert h.active and h.target == (0.1, 0.2, 0.3) and (h.stiffness, h.damping) == (800.0, 40.0)
    p.new_round()
    assert p.round_messages == []


def test_a_round_is_logged_and_noted_as_its_record():
    p = Person(Cfg())
    p.round = 2
    a = p.finish_round(3.0, Round(round=2, feedback=True, success=False, ended="timeout", seen_m=0.01))
    assert a.event == "stop" and a.note == "round_finished" and type(a.note) is str
    assert a.note_detail == {"round": 2, "feedback": True, "success": False, "ended": "timeout", "seen_m": 0.01}
    assert p.rounds[-1].seen_m == 0.01 and p.phase == "round_end"
    assert Round.from_dict(json.loads(json.dumps(a.note_detail))) == p.rounds[-1]  # over the wire and back
    done = p.finish_session(4.0, True, stage="x")
    assert p.finished and p.success and done.note_detail == {"rounds": 2, "success": True, "stage": "x"}


def test_a_round_record_refuses_a_detail_that_does_not_fit():
    with pytest.raises(ConfigError, match=r"missing \['seen_m'\]"):
        Round.from_dict({"round": 1, "feedback": False, "success": True, "ended": "x"})
    with pytest.raises(ConfigError, match=r"unknown \['extra'\]"):
        Round.from_dict({"round": 1, "feedback": False, "success": True, "ended": "x", "seen_m": 0.0, "extra": 1})


def test_notes_go_out_as_plain_names():
    a = TeacherAction(note=Note.BOX_REMOVED)
    assert a.note == "box_removed" and type(a.note) is str and json.dumps(a.note) == '"box_removed"'
    assert TeacherAction().note == ""
