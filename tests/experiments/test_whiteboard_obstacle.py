"""The whiteboard with an obstacle: the taught loop adapts to pass under a height limit.

A file of its own, so that this session (seed 1, not the shared seed-0 session of ``test_whiteboard.py``)
runs on the other worker beside the whiteboard group rather than after it.
"""

import pytest

from .sessions import run_in_process


@pytest.mark.slow
def test_obstacle_adaptation():
    res, rec, m = run_in_process("whiteboard-obstacle", seed=1, max_time_s=600.0)
    assert m["adapt_success"], m
    assert m["adapt_clearance_m"] > 0  # the adapted loops pass under the height limit
    assert m["adapt_feedback_messages"] > 0
    assert m["adapt_consistency_m"] < 0.006
