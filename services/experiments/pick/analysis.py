"""Pick and place with the learned gripper (issue #30): one kinesthetic demonstration with two gripper button
presses (close at A, open at B), then rounds of execution until one places the block at B without any input.

The policy learns the gripper along the demonstration (:mod:`ilosa.gripper`: the width of the nearest
demonstrated point in the kernel's metric, with hysteresis) beside attractor and stiffness; a person's gripper
press while executing re-labels the gripper near the hand (a gripper correction). Per run, from the teacher's
round records and the recording: ``success`` (the last round placed the block at B within the scene's 2 cm,
let go, and was clean: no input), ``place_error_m`` (|block − B| in xy at the end of the last round [m]),
``rounds``, ``gripper_corrections`` (presses while executing), ``held_s`` (how long the last round held the
block off the table [s]) and the session metrics every experiment reports (demonstration time, feedback,
points). The summary counts the successes over the seeds and gives the max/mean/min of the rest.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..contract import Note, PolicyEvent
from ..metrics import stats
from ..recording import Recording
from .teacher import PickRound

SUMMARY_KEYS = ("demo_time_s", "place_error_m", "rounds", "gripper_corrections", "held_s")


def analyse(rec: Recording, teacher_rounds: list) -> dict[str, Any]:
    """Per-run metrics (module docstring) from the recording and the teacher's round records (the recording's
    ``round_finished`` notes when none are given)."""
    rounds = [PickRound.of(r) for r in (teacher_rounds or [e[3] for e in rec.events_named(Note.ROUND_FINISHED)])]
    corrections = len([e for e in rec.events if e[2] == "gripper_corrected"])
    out: dict[str, Any] = {"rounds": len(rounds), "gripper_corrections": corrections,
                           "demos": len(rec.events_named(PolicyEvent.RECORDING_STARTED))}
    if not rounds:
        return {**out, "success": False, "place_error_m": math.nan, "held_s": 0.0}
    last = rounds[-1]
    ends = [e[0] for e in rec.events_named(Note.ROUND_FINISHED)]
    starts = [e[0] for e in rec.events_named(Note.ROUND_STARTED)]
    held_s = 0.0
    if ends and starts:
        w = rec.window(starts[-1], ends[-1])
        held = np.array([bool(task.get("held", False)) for task in w.task], dtype=bool)
        if len(w.t) > 1:
            dt = np.diff(w.t)
            held_s = float(np.sum(dt[held[:-1]]))
    return {**out, "success": bool(last.success and not last.feedback), "place_error_m": float(last.place_error_seen),
            "held_s": held_s, "ended": last.ended}


def summarise(runs: list[dict]) -> dict[str, Any]:
    out: dict[str, Any] = {k: stats([r.get(k) for r in runs]) for k in SUMMARY_KEYS}
    out["successes"] = sum(bool(r.get("success")) for r in runs)
    out["runs"] = len(runs)
    return out
