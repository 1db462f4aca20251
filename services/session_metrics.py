"""The unplug session's metrics (paper Table I), computed live from the messages of a teaching session.

The logger (``services/logger.py``) feeds every session to it, whatever the task; the success test
(plug out, TCP within 3 cm of the goal) is the unplug task's, and the other experiments' analyses
replace it with their own. No Zenoh here.

Fed every decoded message in arrival order by the logger (:meth:`SessionMetrics.feed`):

- demonstration time: robot time from ``recording_started`` to ``recording_stopped`` (policy events),
  summed over demonstrations [s];
- feedback time: robot time explicitly spent giving corrective input. Non-zero ``feedback`` messages
  closer than ``gap_s`` belong to one continuous push; a push lasts from its first message to its
  last plus one device period (the median gap inside pushes, or ``1/20 s``) [s];
- data efficiency: share of feedback inputs (corrections and goal marks) that modified existing data
  instead of appending a point, from the policy's counters (paper §IV);
- goal error: distance from the TCP to the scene's goal when the teacher ends the clean round [m];
- rounds of correction: rounds the teacher needed, the clean one excluded.
"""

from __future__ import annotations

import collections
import math
from typing import Any

import numpy as np

from ..contract import Note, PolicyEvent
from ..metrics import GOAL_TOLERANCE_M, PUSH_GAP_S, data_efficiency, push_time


class SessionMetrics:
    def __init__(self, gap_s: float = PUSH_GAP_S, goal_tolerance: float = GOAL_TOLERANCE_M) -> None:
        self.gap_s, self.goal_tolerance = gap_s, goal_tolerance
        self._states: collections.OrderedDict[float, dict] = collections.OrderedDict()
        self._demo_start: float | None = None
        self.demo_times: list[float] = []
        self._push_times: list[float] = []
        self.feedback_messages = 0
        self.policy_status: dict | None = None
        self.rounds: list[dict] = []
        self._pending_rounds: list[dict] = []
        self.session: dict | None = None
        self.safe_holds = 0
        self.first_t: float | None = None
        self.last_t = 0.0

    def feed(self, kind: str, msg: dict) -> None:
        if kind == "state":
            t = float(msg["t"])
            self.first_t = t if self.first_t is None else self.first_t
            self.last_t = max(self.last_t, t)
            self._states[t] = {"tcp_pos": np.asarray(msg["tcp_pos"]), "task": msg["task"]}
            while len(self._states) > 4000:
                self._states.popitem(last=False)
            self._resolve()
        elif kind == "feedback":
            if any(v != 0.0 for v in msg["translation"]):
                self.feedback_messages += 1
                self._push_times.append(float(msg["t"]))
        elif kind == "policy_status":
            self.policy_status = msg
        elif kind == "event":
            self._event(msg)

    def _event(self, msg: dict) -> None:
        name, t, detail = msg["name"], float(msg["t"]), msg["detail"]
        if name == PolicyEvent.RECORDING_STARTED:
            self._demo_start = t
        elif name == PolicyEvent.RECORDING_STOPPED and self._demo_start is not None:
            self.demo_times.append(t - self._demo_start)
            self._demo_start = None
        elif name == Note.ROUND_FINISHED:
            self._pending_rounds.append({"t": t, **detail})
            self._resolve()
        elif name == Note.SESSION_FINISHED:
            self.session = dict(detail)
        elif name == "safe_hold_entered":
            self.safe_holds += 1

    def _resolve(self) -> None:
        still = []
        for r in self._pending_rounds:
            st = self._states.get(r["t"])
            if st is None:
                still.append(r)
                continue
            goal = st["task"].get("goal")
            err = float(np.linalg.norm(st["tcp_pos"] - np.asarray(goal))) if goal is not None else math.nan
            plug_out = not bool(st["task"].get("plug_seated", False))
            self.rounds.append({**r, "goal_error_m": err, "plug_out": plug_out,
                                "success": plug_out and err <= self.goal_tolerance})
        self._pending_rounds = still

    def feedback_time(self) -> float:
        return push_time(self._push_times, self.gap_s)

    def result(self) -> dict[str, Any]:
        ps = self.policy_status or {}
        n_inputs = int(ps.get("n_corrections", 0))
        n_app = int(ps.get("n_appended", 0))
        final = self.rounds[-1] if self.rounds else None
        return {
            "demo_time_s": float(sum(self.demo_times)),
            "demo_times_s": [float(d) for d in self.demo_times],
            "feedback_time_s": float(self.feedback_time()),
            "feedback_messages": self.feedback_messages,
            "feedback_inputs": n_inputs,
            "appended": n_app,
            "data_efficiency": data_efficiency(n_inputs, n_app),
            "n_points": int(ps.get("n_points", 0)),
            "rounds": len(self.rounds),
            "rounds_of_correction": sum(1 for r in self.rounds if r.get("feedback")),
            "round_details": [{k: v for k, v in r.items()} for r in self.rounds],
            "goal_error_m": float(final["goal_error_m"]) if final else math.nan,
            "plug_out": bool(final["plug_out"]) if final else False,
            "success": bool(final and final["success"] and not final.get("feedback", True)),
            "safe_holds": self.safe_holds,
            "session_time_s": float(self.last_t - (self.first_t or 0.0)),
        }
