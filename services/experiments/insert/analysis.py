"""Plug insertion by fifteen non-expert teachers (paper §IV, "Evaluation with Non-Expert Users", Table V).

A square peg (20 mm) goes into a square hole with 1 mm clearance, 30 mm deep; the socket's mouth has a
45° lead-in bevel 6 mm deep (33 mm wide at the top), like a real socket's guiding entry, and the
straight part below keeps the 1 mm clearance. Each run is one simulated participant
(:mod:`.teacher`, persona drawn from the run's seed): a kinesthetic demonstration, then
rounds of execution with corrections, the goal labelled once the peg is in, until a round inserts the
peg without any input. The policy uses the paper's plugging parameters (K_max 4000 N/m, Δ_lim
0.02 m) and one setting a user would choose for a millimetre task: the kernel lengthscales are
trained within [0.025, 0.1] m instead of [0.025, 0.2] m (:data:`POLICY_CONFIG`).

Per run (:func:`analyse`, from the recording and the teacher's round reports): rounds of correction
(rounds with any input, corrections or the goal label; the clean verification round is not one),
feedback time (time spent pushing the SpaceNavigator, pushes closer than 0.2 s counted as one
continuous input lasting to one device period after the last message), total time (demonstration
plus every round, the verification included), success, data efficiency of the corrections.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..contract import POLICY, TEACHER, Note, PolicyEvent
from ..metrics import data_efficiency, demo_time, spans, stats
from ..recording import Recording
from .teacher import InsertRound

#: the paper's plugging parameters (§IV: "the only change ... K_max = 4000 N/m and ... 0.02 m"), and
#: lengthscales trained up to 0.1 m (the default initial value) rather than 0.2 m: the task's features
#: (a 33 mm mouth, a 4 cm descent after a 15 cm carry) are centimetres apart, and at 0.2 m the field
#: blends the carry's sideways attractor into the descent, so the first execution lands 5-20 mm off
POLICY_CONFIG = {"k_max": 4000.0, "delta_lim": 0.02, "lengthscale_bounds": (0.025, 0.1)}

TARGET_MEAN_ROUNDS = 2.07

SUCCESS_DEPTH_M = 0.025


def _depth_at(rec: Recording, t: float) -> float:
    return float(rec.task[rec.at(t)].get("insertion_depth", 0.0)) if rec.task else math.nan


def analyse(rec: Recording, teacher_rounds: list) -> dict[str, Any]:
    """Per-run metrics of one participant, from the recording (events and task state)."""
    demos = spans(rec, PolicyEvent.RECORDING_STARTED, PolicyEvent.RECORDING_STOPPED, POLICY)
    demo_s = demo_time(rec)
    demo_depth = _depth_at(rec, demos[-1][1]) if demos else math.nan
    finished = {round(t, 6): InsertRound.from_dict(d) for t, src, n, d in rec.events
                if n == Note.ROUND_FINISHED and src == TEACHER}
    rounds = []
    for a, b in spans(rec, Note.ROUND_STARTED, Note.ROUND_FINISHED, TEACHER):
        r = finished[round(b, 6)]
        w = rec.window(a, b)
        depth = np.array([tk.get("insertion_depth", 0.0) for tk in w.task]) if w.task else np.zeros(1)
        rounds.append({"round": r.round, "duration_s": b - a, "feedback": bool(r.feedback),
                       "feedback_time_s": float(r.feedback_time_s), "feedback_messages": int(r.feedback_messages),
                       "pushes": r.pushes, "ended": r.ended,
                       "inserted": bool(_depth_at(rec, b) >= SUCCESS_DEPTH_M),
                       "final_depth_m": _depth_at(rec, b), "max_depth_m": float(depth.max())})
    if not rounds and teacher_rounds:  # a recording without round markers: trust the teacher's account
        rounds = [dict(InsertRound.of(r).to_dict(), duration_s=math.nan) for r in teacher_rounds]
    session = [d for _, src, n, d in rec.events if n == Note.SESSION_FINISHED and src == TEACHER]
    persona = dict(session[-1].get("persona", {})) if session else {}
    if not persona:
        started = [d for _, src, n, d in rec.events if n == Note.DEMONSTRATION_STARTED]
        persona = dict(started[0].get("persona", {})) if started else {}
    last = rounds[-1] if rounds else None
    success = bool(last and last["inserted"] and not last["feedback"])
    goal_marks = rec.events_named(PolicyEvent.GOAL_MARKED, POLICY)
    trained = rec.events_named(PolicyEvent.TRAINED, POLICY)
    stops = rec.events_named(PolicyEvent.EXECUTING_STOPPED, POLICY)
    n0 = int(trained[0][3].get("n_points", 0)) if trained else 0
    n1 = int(stops[-1][3].get("n_points", n0)) if stops else n0
    messages = int(sum(r["feedback_messages"] for r in rounds))
    appended = max(n1 - n0 - len(goal_marks), 0)
    retries = [d for _, _, n, d in rec.events if n == Note.DEMONSTRATION_FINISHED]
    return {
        "success": success,
        "rounds": len(rounds),
        "rounds_of_correction": int(sum(1 for r in rounds if r["feedback"])),
        "feedback_time_s": float(sum(r["feedback_time_s"] for r in rounds)),
        "demo_time_s": demo_s,
        "total_time_s": demo_s + float(sum(r["duration_s"] for r in rounds)),
        "demo_depth_m": demo_depth,
        "demo_retries": int(retries[0].get("retries", 0)) if retries else 0,
        "goal_marked": bool(goal_marks),
        "goal_depth_m": _depth_at(rec, goal_marks[0][0]) if goal_marks else math.nan,
        "correction_messages": messages,
        "appended_by_corrections": appended,
        "data_efficiency": data_efficiency(messages, appended),
        "final_depth_m": last["final_depth_m"] if last else math.nan,
        "persona": persona,
        "round_details": rounds,
    }


def summarise(runs: list[dict]) -> dict[str, Any]:
    """Table V's max/mean/min, and how many participants succeeded."""
    out: dict[str, Any] = {k: stats([r[k] for r in runs]) for k in ("feedback_time_s", "total_time_s",
                                                                     "rounds_of_correction", "demo_time_s",
                                                                     "data_efficiency")}
    ok = [r for r in runs if r["success"]]
    out["successes"] = len(ok)
    out["runs"] = len(runs)
    out["rounds_of_correction_successful"] = stats([r["rounds_of_correction"] for r in ok])
    mean_rounds = out["rounds_of_correction"]["mean"]
    out["target"] = {"all_succeed": len(ok) == len(runs),
                     "mean_rounds_at_most_2.07": bool(mean_rounds <= TARGET_MEAN_ROUNDS) if ok else False}
    helped = [r for r in runs if any(d.get("inserted") and d.get("feedback") for d in r.get("round_details", []))]
    out["inserted_with_help"] = len(helped)  # participants who got the peg in at least once by correcting
    pushed = lambda d: bool(d.get("feedback_messages", 0))  # noqa: E731 - SpaceNavigator input, not just the label
    out["first_round_corrected"] = sum(1 for r in runs if r.get("round_details") and pushed(r["round_details"][0]))
    out["ever_corrected"] = sum(1 for r in runs if any(pushed(d) for d in r.get("round_details", [])))
    habits: dict[str, list[dict]] = {}
    for r in runs:
        habits.setdefault(r.get("persona", {}).get("habit", "?"), []).append(r)
    out["by_habit"] = {h: {"runs": len(rs), "successes": sum(r["success"] for r in rs),
                           "mean_rounds": float(np.mean([r["rounds_of_correction"] for r in rs]))}
                       for h, rs in sorted(habits.items())}
    careful: dict[str, list[dict]] = {}
    for r in runs:
        careful.setdefault(str(r.get("persona", {}).get("presses_home", "?")), []).append(r)
    out["by_presses_home"] = {k: {"runs": len(rs), "successes": sum(r["success"] for r in rs),
                                  "mean_rounds": float(np.mean([r["rounds_of_correction"] for r in rs]))}
                              for k, rs in sorted(careful.items())}
    return out
