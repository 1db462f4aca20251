"""The unplug task's success test, applied to a session's recording: plug out and TCP within 3 cm of the goal.

Every round the teacher finished (its ``round_finished`` note at robot time t) is judged at the robot state of
that same t: goal error = |TCP − the scene's goal| [m] (NaN when the scene has none), plug out = the task's
``plug_seated`` is false, success = plug out and goal error ≤ ``goal_tolerance``. The session succeeded when
its last round did and was clean (no feedback). A round whose state the source does not hold is left out.

The live metrics (:mod:`services.session_metrics`) count the rounds; this test is the unplug task's, so it
runs on what the logger recorded (:class:`..recording.Recording`) or on the in-process harness's states.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable

import numpy as np

from ..contract import Note
from ..metrics import GOAL_TOLERANCE_M
from ..recording import Recording

#: the state of a robot time t [s]: (TCP position (3,) [m], task dict), or None when there is none at t
StateAt = Callable[[float], "tuple[np.ndarray, dict] | None"]


def judge_rounds(rounds: Iterable[dict], state_at: StateAt,
                 goal_tolerance: float = GOAL_TOLERANCE_M) -> dict[str, Any]:
    """Goal error, plug out and success of the last judged round, and every judged round's details.

    rounds: ``{"t": robot time [s], **note detail}`` in order (``SessionMetrics.rounds``).
    """
    judged = []
    for r in rounds:
        st = state_at(float(r["t"]))
        if st is None:
            continue
        tcp_pos, task = st
        goal = task.get("goal")
        err = float(np.linalg.norm(np.asarray(tcp_pos) - np.asarray(goal))) if goal is not None else math.nan
        plug_out = not bool(task.get("plug_seated", False))
        judged.append({**r, "goal_error_m": err, "plug_out": plug_out,
                       "success": plug_out and err <= goal_tolerance})
    final = judged[-1] if judged else None
    return {"goal_error_m": float(final["goal_error_m"]) if final else math.nan,
            "plug_out": bool(final["plug_out"]) if final else False,
            "success": bool(final and final["success"] and not final.get("feedback", True)),
            "round_details": judged}


def recording_state_at(rec: Recording) -> StateAt:
    """:data:`StateAt` of a recording: its state of exactly robot time t."""
    def state_at(t: float):
        i = int(np.searchsorted(rec.t, t))
        return (rec.tcp_pos[i], rec.task[i]) if i < len(rec.t) and rec.t[i] == t else None
    return state_at


def outcome(rec: Recording, goal_tolerance: float = GOAL_TOLERANCE_M) -> dict[str, Any]:
    """:func:`judge_rounds` of the recording's ``round_finished`` notes, each at its own state."""
    rounds = [{"t": t, **detail} for t, _src, name, detail in rec.events if name == Note.ROUND_FINISHED]
    return judge_rounds(rounds, recording_state_at(rec), goal_tolerance)
