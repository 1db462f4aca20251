"""Disturbance rejection (paper §IV-A, Table II): a policy taught as in ``unplug`` executed while
N(10, 5) N per axis is applied every 0.2 s (a random sign per axis), with and without the stabilisation
prior, the prior bounded at 20 N as in the authors' later code. The goal error is the mean distance from
the goal over the last 2 s of a 10 s disturbed execution.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..contract import Note
from ..metrics import stats
from ..recording import Recording

#: a run whose mean error exceeds this [m] diverged
DIVERGED_M = 0.1


def disturbed_window(rec: Recording) -> Recording | None:
    """The part of the recording under the disturbance (None without its start and end notes)."""
    start = rec.events_named(Note.DISTURBANCE_STARTED)
    end = rec.events_named(Note.DISTURBED_RUN_FINISHED)
    if not start or not end:
        return None
    return rec.window(start[0][0], end[0][0])


def disturbed_goal_error(rec: Recording, last_s: float = 2.0) -> dict[str, float]:
    """Distance to the goal while disturbed: mean over the last ``last_s``, maximum and final [m]."""
    w = disturbed_window(rec)
    if w is None:
        return {"goal_error_m": math.nan, "max_error_m": math.nan}
    t1 = rec.events_named(Note.DISTURBED_RUN_FINISHED)[0][0]
    goal = np.asarray(w.task[-1]["goal"])
    d = np.linalg.norm(w.tcp_pos - goal, axis=1)
    tail = d[w.t >= t1 - last_s]
    return {"goal_error_m": float(tail.mean()), "max_error_m": float(d.max()), "final_error_m": float(d[-1])}


def summarise(runs: list[dict]) -> dict[str, Any]:
    """Table II's max/mean/min with and without the prior, diverged runs and the ratio of the means."""
    with_p = [r["with_prior"]["goal_error_m"] for r in runs]
    without = [r["without_prior"]["goal_error_m"] for r in runs]
    s = {"goal_error_with_prior_m": stats(with_p), "goal_error_without_prior_m": stats(without),
         "diverged_without_prior": sum(1 for v in without if v > DIVERGED_M),
         "diverged_with_prior": sum(1 for v in with_p if v > DIVERGED_M)}
    s["ratio_without_over_with"] = (s["goal_error_without_prior_m"]["mean"] /
                                    max(s["goal_error_with_prior_m"]["mean"], 1e-12))
    return s
