"""Feedback is applied once: a replayed or duplicated ``feedback`` message is dropped before it corrects.

Every publisher fills in ``seq`` (a uint32 that wraps) and stamps ``t`` with the robot time of the last
state it saw, so a message is named by ``(source, seq, t)``; a replay sends the very same bytes again, a
duplicate in transport too. Per ``source`` the gate keeps the names of the last :data:`WINDOW` messages
it let through and the newest robot time ``T`` among them; ``C`` is the robot time of the newest state
the policy saw (:meth:`FeedbackGate.clock`). A message is *fresh*, and let through, iff

- its ``(seq, t)`` is not among those remembered (else :attr:`Drop.REPLAYED`),
- ``t >= T - MAX_AGE_S``: older bytes (recorded earlier and sent again once the window has moved on)
  are refused by their own time stamp (:attr:`Drop.OLD`), and
- ``t <= C + MAX_AGE_S`` once a state has been seen: a stamp from beyond the robot's clock is not a robot
  time (:attr:`Drop.AHEAD`). It is refused, and it never becomes ``T``: one such message (a teleop that has
  not yet seen a state stamps its monotonic clock, hours of uptime; or a stranger's) would otherwise make
  every later message of its source "older than its newest", and a person's corrections would all be
  dropped for good.

Before any state (``C`` unknown) a message is let through if its name is new, and its ``t`` is not kept as ``T``.
A restarted publisher starts ``seq`` at 0 again, but with the robot's current ``t``, so it is fresh. A
restarted plant starts robot time again: when a state's ``t`` goes back by more than ``MAX_AGE_S``
(:meth:`FeedbackGate.clock`) the gate forgets everything. The messages are not authenticated here (that is the
deployment's job, see the README's security section): the gate stops the same bytes working twice.
"""

from __future__ import annotations

import collections
import enum
import logging
import math
from typing import Mapping

log = logging.getLogger("ilosa.policy")

#: names remembered per source (a device at 1 kHz: one second of them)
WINDOW = 1024
#: robot seconds a message may be older than the newest one of its source, or newer than the newest state
MAX_AGE_S = 1.0


class Drop(enum.Enum):
    """Why a feedback message was not let through."""

    REPLAYED = "its (source, seq, t) was let through before"
    OLD = "its t is more than MAX_AGE_S older than its source's newest"
    AHEAD = "its t is more than MAX_AGE_S ahead of the newest robot state"


class FeedbackGate:
    """Which ``feedback`` messages are fresh (see the module text). Not thread-safe: the caller locks.

    Counters: ``dropped`` (replayed or old: the status's ``feedback_replayed``) and ``ahead`` (stamped ahead of
    the robot clock: ``feedback_ahead``)."""

    def __init__(self, window: int = WINDOW, max_age_s: float = MAX_AGE_S) -> None:
        self.window, self.max_age_s = int(window), float(max_age_s)
        self._seen: dict[str, tuple[set, collections.deque]] = {}
        self._newest: dict[str, float] = {}
        self._clock = -math.inf
        self.dropped = 0  # messages refused as replays or duplicates
        self.ahead = 0  # messages refused for a time stamp ahead of the robot clock

    def clock(self, t: float) -> None:
        """The robot time of a state; a clock that went back (a restarted plant) clears the memory."""
        t = float(t)
        if t < self._clock - self.max_age_s:
            self._seen.clear()
            self._newest.clear()
        self._clock = t

    def check(self, msg: Mapping) -> Drop | None:
        """None (and ``msg`` remembered) if ``msg`` is fresh; otherwise why it is dropped (counted)."""
        source, name, t = str(msg["source"]), (int(msg["seq"]), float(msg["t"])), float(msg["t"])
        seen, order = self._seen.setdefault(source, (set(), collections.deque()))
        newest = self._newest.get(source, -math.inf)
        if name in seen:
            drop = Drop.REPLAYED
        elif t < newest - self.max_age_s:
            drop = Drop.OLD
        elif self._clock > -math.inf and t > self._clock + self.max_age_s:
            drop = Drop.AHEAD
        else:
            seen.add(name)
            order.append(name)
            if len(order) > self.window:
                seen.discard(order.popleft())
            if self._clock > -math.inf:
                self._newest[source] = max(t, newest)
            return None
        if drop is Drop.AHEAD:
            self.ahead += 1
            if self.ahead <= 10 or self.ahead % 100 == 0:  # never silent; a flood does not flood the log
                log.warning("feedback from %s dropped: t = %.3f s is ahead of the robot clock %.3f s (has that "
                            "sender seen a robot state?); feedback_ahead %d", source, t, self._clock, self.ahead)
        else:
            self.dropped += 1
        return drop

    def fresh(self, msg: Mapping) -> bool:
        """True (and remembered) if ``msg`` was not let through before and its ``t`` can be a robot time."""
        return self.check(msg) is None
