"""What an experiment's analysis reads: the robot's motion and the session's events, from either source.

:class:`Recording` holds arrays over the robot state stream (robot time ``t`` [s], ``tcp_pos`` (N, 3) [m],
``twist`` (N, 6), ``q`` (N, 7), per-tick ``task`` dicts, the commanded ``stiffness`` (N, 3) where
known) and the list of events ``(t, source, name, detail)``. :func:`from_trace` converts an
in-process run; :func:`from_mcap` reads what the logger recorded from the real processes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..keys import Keys


@dataclass
class Recording:
    t: np.ndarray
    tcp_pos: np.ndarray
    twist: np.ndarray
    q: np.ndarray
    task: list[dict]
    events: list[tuple[float, str, str, dict]]

    def window(self, t0: float, t1: float) -> "Recording":
        """The part of the recording with t0 <= t <= t1."""
        m = (self.t >= t0) & (self.t <= t1)
        idx = np.flatnonzero(m)
        return Recording(self.t[m], self.tcp_pos[m], self.twist[m], self.q[m], [self.task[i] for i in idx],
                         [e for e in self.events if t0 <= e[0] <= t1])

    def events_named(self, name: str, source: str | None = None) -> list[tuple[float, str, str, dict]]:
        return [e for e in self.events if e[2] == name and (source is None or e[1] == source)]

    def at(self, t: float) -> int:
        """Index of the last state at or before robot time t."""
        return int(max(0, np.searchsorted(self.t, t, side="right") - 1))


def from_trace(trace) -> Recording:
    """From :class:`services.experiments.inprocess.Trace`."""
    a = trace.arrays()
    return Recording(a["t"], a["tcp_pos"], a["twist"], a["q"], list(trace.task), list(trace.events))


def from_mcap(path: str | Path, robot: str = "panda") -> Recording:
    """From an MCAP file written by the logger."""
    from mcap.reader import make_reader

    t, pos, tw, q, task, events = [], [], [], [], [], []
    k = Keys(robot)
    state_topic, events_prefix = k.state, k.events_prefix
    seen: set[int] = set()
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.topic == state_topic:
                m = json.loads(message.data)
                if m["seq"] in seen:  # the lockstep plant published it again (its answer was late): one state
                    continue
                seen.add(m["seq"])
                t.append(m["t"])
                pos.append(m["tcp_pos"])
                tw.append(m["twist"])
                q.append(m["q"])
                task.append(m["task"])
            elif channel.topic.startswith(events_prefix):
                m = json.loads(message.data)
                events.append((m["t"], m["source"], m["name"], m["detail"]))
    order = np.argsort(np.asarray(t), kind="stable")
    return Recording(np.asarray(t)[order], np.asarray(pos).reshape(-1, 3)[order],
                     np.asarray(tw).reshape(-1, 6)[order], np.asarray(q).reshape(-1, 7)[order],
                     [task[i] for i in order], sorted(events, key=lambda e: e[0]))
