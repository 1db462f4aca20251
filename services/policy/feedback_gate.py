"""Feedback is applied once: a replayed or duplicated ``feedback`` message is dropped before it corrects.

Every publisher fills in ``seq`` (a uint32 that wraps) and stamps ``t`` with the robot time of the last
state it saw, so a message is named by ``(source, seq, t)``; a replay sends the very same bytes again, a
duplicate in transport too. Per ``source`` the gate keeps the names of the last :data:`WINDOW` messages
it let through and the newest robot time ``T`` among them. A message is *fresh*, and let through, iff

- its ``(seq, t)`` is not among those remembered, and
- ``t >= T - MAX_AGE_S``: older bytes (recorded earlier and sent again once the window has moved on)
  are refused by their own time stamp.

A restarted publisher starts ``seq`` at 0 again, but with the robot's current ``t``, so it is fresh. A
restarted plant starts robot time again: when a state's ``t`` goes back by more than ``MAX_AGE_S``
(:meth:`FeedbackGate.clock`) the gate forgets everything. The messages are not authenticated here (that is the
deployment's job, see the README's security section): the gate stops the same bytes working twice.
"""

from __future__ import annotations

import collections
from typing import Mapping

#: names remembered per source (a device at 1 kHz: one second of them)
WINDOW = 1024
#: robot seconds a message may be older than the newest one of its source
MAX_AGE_S = 1.0


class FeedbackGate:
    """Which ``feedback`` messages are fresh (see the module text). Not thread-safe: the caller locks."""

    def __init__(self, window: int = WINDOW, max_age_s: float = MAX_AGE_S) -> None:
        self.window, self.max_age_s = int(window), float(max_age_s)
        self._seen: dict[str, tuple[set, collections.deque]] = {}
        self._newest: dict[str, float] = {}
        self._clock = float("-inf")
        self.dropped = 0  # messages refused as replays or duplicates

    def clock(self, t: float) -> None:
        """The robot time of a state; a clock that went back (a restarted plant) clears the memory."""
        t = float(t)
        if t < self._clock - self.max_age_s:
            self._seen.clear()
            self._newest.clear()
        self._clock = t

    def fresh(self, msg: Mapping) -> bool:
        """True (and remembered) if ``msg`` was not let through before; False (counted) for a replay."""
        source, name, t = str(msg["source"]), (int(msg["seq"]), float(msg["t"])), float(msg["t"])
        seen, order = self._seen.setdefault(source, (set(), collections.deque()))
        if name in seen or t < self._newest.get(source, float("-inf")) - self.max_age_s:
            self.dropped += 1
            return False
        seen.add(name)
        order.append(name)
        if len(order) > self.window:
            seen.discard(order.popleft())
        self._newest[source] = max(t, self._newest.get(source, float("-inf")))
        return True
