"""TeachingSession asks for the plant's resume exactly when it starts (or re-asks) to move the arm."""

from __future__ import annotations

import numpy as np

from services.policy.teaching import TeachingSession


def state(t: float, x: float) -> dict:
    return {"seq": int(round(t * 100)), "t": t, "tcp_pos": np.array([0.45 + x, 0.0, 0.3]),
            "tcp_quat": np.array([0.0, 1.0, 0.0, 0.0]), "q": np.zeros(7)}


def test_resume_is_wanted_on_record_and_execute_only():
    s = TeachingSession(seed=0)
    s.tick(state(0.0, 0.0), [], [])
    assert not s.resume_wanted                       # idle commands hold: nothing to resume for
    s.tick(state(0.01, 0.0), ["record"], [])
    assert s.resume_wanted and s.mode == "recording"
    s.resume_wanted = False                           # the owner sent it
    for i in range(2, 60):
        s.tick(state(i * 0.01, 0.002 * i), [], [])
    assert not s.resume_wanted
    s.tick(state(0.6, 0.12), ["train"], [])
    assert s.mode == "trained" and not s.resume_wanted
    s.tick(state(0.61, 0.12), ["execute"], [])
    assert s.mode == "executing" and s.resume_wanted
    s.resume_wanted = False
    s.tick(state(0.63, 0.12), ["stop"], [])
    s.tick(state(0.64, 0.12), ["goal"], [])
    assert not s.resume_wanted


def test_execute_without_a_policy_wants_no_resume():
    s = TeachingSession(seed=0)
    s.tick(state(0.0, 0.0), ["execute"], [])  # refused: nothing trained
    assert s.mode == "idle" and not s.resume_wanted
