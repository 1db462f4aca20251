"""Unplugging (paper §IV-A, Table I): one demonstration (``unplug``) or three at different heights
(``unplug-multi``), corrections until the plug comes out and the goal is reached (3 cm).

Per run: demonstration time, feedback time, data efficiency, goal error and success come from the
session metrics the logger computes (:class:`services.session_metrics.SessionMetrics`) and the task's
success test on the recording (:func:`.outcome.outcome`, applied by the runner); the analysis adds the
number of demonstrations. The summary is Table I's max/mean/min.
"""

from __future__ import annotations

from typing import Any

from ..contract import PolicyEvent
from ..metrics import stats
from ..recording import Recording

#: Table I's metrics, in its order
TABLE_KEYS = ("demo_time_s", "feedback_time_s", "data_efficiency", "goal_error_m")


def analyse(rec: Recording) -> dict[str, Any]:
    """What the session metrics do not have: how many demonstrations were recorded."""
    return {"demos": len(rec.events_named(PolicyEvent.RECORDING_STARTED))}


def summarise(runs: list[dict]) -> dict[str, Any]:
    """Table I's max/mean/min over runs, and how many succeeded."""
    out: dict[str, Any] = {k: stats([r[k] for r in runs]) for k in TABLE_KEYS}
    out["successes"] = sum(bool(r["success"]) for r in runs)
    out["runs"] = len(runs)
    return out
