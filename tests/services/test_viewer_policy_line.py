"""The viewer's overlay line of the policy: samples while recording, optimiser runs while training, else points.

The counters are those a real policy server publishes (``tests/services/test_ctl.py`` checks them against the
recorded file and the training); here the line is checked for each mode.
"""

from __future__ import annotations

from services.plant.viewer import policy_line

from .messages import VALID


def _status(mode: str, **counters) -> dict:
    return {**VALID["policy_status"], "mode": mode, "n_points": 0 if mode == "recording" else 42,
            "counters": {"ticks": 5, **counters}}


def test_policy_line_counts_what_the_mode_is_about():
    assert policy_line(_status("recording", samples_recorded=37)) == "recording  (37 samples)"
    assert policy_line(_status("training", samples_recorded=37, training_runs_done=4, training_runs=21,
                               training_log_likelihood=415.414)) == \
        "training  (run 4 of 21, log-likelihood 415.4)"
    assert policy_line(_status("executing", samples_recorded=37)) == "executing  (42 points)"
    assert policy_line(_status("training")) == "training  (42 points)"  # lockstep: no progress counters
    assert policy_line({}) == "?  (0 points)"
