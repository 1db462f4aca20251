"""The live metrics of a teaching session, whatever its task, from its messages (paper §IV). No Zenoh here.

The logger (``services/foxglove/logger.py``) feeds every decoded message in arrival order (:meth:`SessionMetrics.feed`)
and publishes :meth:`SessionMetrics.result` on ``metrics``; the in-process harness feeds the same messages.
Nothing here knows a task: whether a round succeeded is each experiment's own test, applied to the recording
(the unplug task's is :mod:`services.experiments.unplug.outcome`).

- demonstration time: robot time from ``recording_started`` to ``recording_stopped`` (policy events),
  summed over demonstrations [s];
- feedback time: robot time explicitly spent giving corrective input (:func:`push_time`): non-zero
  ``feedback`` messages closer than ``gap_s`` belong to one continuous push, which lasts from its first
  message to its last plus one device period (the median gap inside pushes, or ``1/20 s``) [s];
- data efficiency: share of feedback inputs (corrections and goal marks) that modified existing data
  instead of appending a point, from the policy's counters (:func:`data_efficiency`);
- counters: feedback messages, rounds the teacher finished (``round_finished`` notes) and those with
  feedback (rounds of correction), safe holds, the session's robot time.
"""

from __future__ import annotations

import math
from typing import Any, Iterable

import numpy as np

#: messages closer than this [s] belong to one continuous push
PUSH_GAP_S = 0.2
#: the SpaceNavigator's message period [s] when a push has no inner gap to measure it by
DEVICE_PERIOD_S = 1.0 / 20.0

#: the events the metrics read (the policy's and the teacher's names, as ``services.experiments.contract``
#: spells them; the wire carries them as plain strings)
RECORDING_STARTED, RECORDING_STOPPED = "recording_started", "recording_stopped"
ROUND_FINISHED, SESSION_FINISHED, SAFE_HOLD_ENTERED = "round_finished", "session_finished", "safe_hold_entered"


def push_time(times: Iterable[float], gap_s: float = PUSH_GAP_S, period_s: float | None = None) -> float:
    """Time spent pushing the device [s] from the sorted times [s] of its non-zero messages.

    Messages closer than ``gap_s`` form one continuous push, which lasts from its first message to its
    last plus one device period: ``period_s``, or when None the median gap inside pushes
    (:data:`DEVICE_PERIOD_S` when there is none).
    """
    ts = [float(t) for t in times]
    if not ts:
        return 0.0
    if period_s is None:
        gaps = np.diff(ts)
        inner = gaps[gaps <= gap_s]
        period_s = float(np.median(inner)) if inner.size else DEVICE_PERIOD_S
    total, start = 0.0, ts[0]
    for prev, cur in zip(ts[:-1], ts[1:]):
        if cur - prev > gap_s:
            total += prev - start + period_s
            start = cur
    return total + ts[-1] - start + period_s


def data_efficiency(inputs: int, appended: int) -> float:
    """Share of ``inputs`` feedback inputs that modified existing data: ``(inputs - appended) / inputs``.

    NaN when ``inputs`` is 0 (no input, nothing to rate).
    """
    return (inputs - appended) / inputs if inputs else math.nan


class SessionMetrics:
    """The task-neutral metrics of one session, fed its messages one by one (``kind``, decoded message)."""

    def __init__(self, gap_s: float = PUSH_GAP_S) -> None:
        self.gap_s = gap_s
        self._demo_start: float | None = None
        self.demo_times: list[float] = []
        self._push_times: list[float] = []
        self.feedback_messages = 0
        self.policy_status: dict | None = None
        self.rounds: list[dict] = []  # {"t": robot time [s], **the teacher's note detail}, in order
        self.session: dict | None = None
        self.safe_holds = 0
        self.first_t: float | None = None
        self.last_t = 0.0

    def feed(self, kind: str, msg: dict) -> None:
        if kind == "state":
            t = float(msg["t"])
            self.first_t = t if self.first_t is None else self.first_t
            self.last_t = max(self.last_t, t)
        elif kind == "feedback":
            if any(v != 0.0 for v in msg["translation"]) or any(v != 0.0 for v in msg.get("rotation", ())):
                self.feedback_messages += 1
                self._push_times.append(float(msg["t"]))
        elif kind == "policy_status":
            self.policy_status = msg
        elif kind == "event":
            self._event(msg)

    def _event(self, msg: dict) -> None:
        name, t, detail = msg["name"], float(msg["t"]), msg["detail"]
        if name == RECORDING_STARTED:
            self._demo_start = t
        elif name == RECORDING_STOPPED and self._demo_start is not None:
            self.demo_times.append(t - self._demo_start)
            self._demo_start = None
        elif name == ROUND_FINISHED:
            self.rounds.append({"t": t, **detail})
        elif name == SESSION_FINISHED:
            self.session = dict(detail)
        elif name == SAFE_HOLD_ENTERED:
            self.safe_holds += 1

    def feedback_time(self) -> float:
        return push_time(self._push_times, self.gap_s)

    def result(self) -> dict[str, Any]:
        ps = self.policy_status or {}
        n_inputs = int(ps.get("n_corrections", 0))
        n_app = int(ps.get("n_appended", 0))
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
            "round_details": [dict(r) for r in self.rounds],
            "safe_holds": self.safe_holds,
            "session_time_s": float(self.last_t - (self.first_t or 0.0)),
        }
