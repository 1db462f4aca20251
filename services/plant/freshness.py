"""Freshness of a real arm's state, judged per topic: its own rate, and its header stamps against the robot's clock.

Pure (no Zenoh, no clock of its own): the backend passes every time in. Two rules, one
:class:`TopicClock` per state topic:

- **its own period.** A topic published at ``rate_hz`` is stale when its newest sample is older
  than ``max(max_state_age, stale_periods / rate_hz)`` [s] (:func:`age_limit`): a 30 Hz joint-state
  topic is not stale between two of its samples under ``--max-state-age 0.05``, while a 1 kHz
  pose topic still is after 50 ms. Without a rate, ``max_state_age`` alone.
- **its header stamps**, against an estimated offset between the robot's clock and ours. For
  each accepted sample d = t_rx − stamp [s] (receipt on our monotonic clock minus the header
  stamp on the robot's); the offset estimate ô is the smallest d of the last ``window`` accepted
  samples (the offset plus the fastest delivery seen). The sample's time on our clock is
  stamp + ô, so its age now is ``now − (stamp + ô)``: a sample that was delayed on the way, or
  replayed, is as old as its stamp says, not as new as its receipt. A stamp that goes backwards is
  refused; so is one more than ``max_clock_step`` [s] *ahead* of the estimate (d < ô − step)
  once ``warmup`` samples are in. After ``resync_after`` refusals in a row the robot's clock is
  taken to have stepped: the estimate restarts from the next sample (logged by the caller).
  A zero stamp (a publisher that does not stamp) falls back to the receipt time.

Every refusal is counted by kind (``stamp_backwards``, ``stamp_ahead``) in :attr:`TopicClock.refused`.

- **the rate it is measured at.** The limit also follows the topic's measured period T̂ (the median of
  the last ``window_periods`` intervals between accepted samples, once ``warmup`` are in): it is
  ``max(limit, min(max_limit, stale_periods · T̂))``. So a joint topic published at 30 Hz under a profile
  that declares 1 kHz (or nothing) gets 100 ms, not 50 ms, while a topic that slows down further is still
  stale past ``max_limit`` [s]; a 1 kHz topic keeps the declared limit.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field


def age_limit(max_state_age: float, rate_hz: float, stale_periods: float) -> float:
    """The age [s] past which a topic published at ``rate_hz`` [Hz] (0: unknown) is stale."""
    if rate_hz > 0:
        return max(float(max_state_age), float(stale_periods) / float(rate_hz))
    return float(max_state_age)


@dataclass
class TopicClock:
    """The freshness of one state topic (see the module docstring); the caller serialises the calls.

    name: the topic (for the stale detail); limit: its :func:`age_limit` [s]; max_clock_step [s].
    """

    name: str
    limit: float
    max_clock_step: float = 0.05
    window: int = 200
    warmup: int = 10
    resync_after: int = 20
    stale_periods: float = 3.0
    max_limit: float = 0.0          # 0: the limit does not follow the measured rate
    window_periods: int = 50
    _intervals: collections.deque = field(default_factory=collections.deque)  # between accepted samples [s]
    _t_prev: float | None = None                                             # the previous one's time [s]
    refused: collections.Counter = field(default_factory=collections.Counter)
    resyncs: int = 0
    _d: collections.deque = field(default_factory=collections.deque)       # (index, d), increasing d
    _n: int = 0                                                              # accepted stamped samples
    _last_stamp: float | None = None
    _t: float | None = None                                                  # newest sample, our clock [s]
    _refused_in_a_row: int = 0

    @property
    def offset(self) -> float | None:
        """The estimated offset ô = min(t_rx − stamp) [s] over the window, None before a stamped sample."""
        return self._d[0][1] if self._d else None

    def accept(self, t_rx: float, stamp: float) -> bool:
        """A sample received at ``t_rx`` (our clock [s]) with header ``stamp`` (the robot's [s]); False: refused."""
        if not (math.isfinite(stamp) and math.isfinite(t_rx)):
            self.refused["stamp_invalid"] += 1
            return False
        if stamp == 0.0:  # not stamped: receipt time only
            self._interval(t_rx)
            self._t = t_rx
            return True
        d = t_rx - stamp
        why = ""
        if self._last_stamp is not None and stamp < self._last_stamp:
            why = "stamp_backwards"
        elif self._n >= self.warmup and d < self._d[0][1] - self.max_clock_step:
            why = "stamp_ahead"
        if why:
            self.refused[why] += 1
            self._refused_in_a_row += 1
            if self._refused_in_a_row >= self.resync_after:  # the robot's clock stepped: start again
                self._d.clear()
                self._n, self._last_stamp, self._refused_in_a_row = 0, None, 0
                self.resyncs += 1
            return False
        self._refused_in_a_row = 0
        self._n += 1
        while self._d and self._d[-1][1] >= d:   # sliding-window minimum
            self._d.pop()
        self._d.append((self._n, d))
        while self._d[0][0] <= self._n - self.window:
            self._d.popleft()
        self._last_stamp = stamp
        self._interval(stamp)
        self._t = stamp + self._d[0][1]
        return True

    def _interval(self, t: float) -> None:
        """Remember the interval since the previous accepted sample (``t`` on one clock: stamps or receipts)."""
        prev, self._t_prev = self._t_prev, t
        if prev is not None and t > prev:
            self._intervals.append(t - prev)
            if len(self._intervals) > self.window_periods:
                self._intervals.popleft()

    @property
    def measured_period(self) -> float | None:
        """The median interval [s] between the last accepted samples, None before ``warmup`` of them."""
        if len(self._intervals) < self.warmup:
            return None
        return float(sorted(self._intervals)[len(self._intervals) // 2])

    def limit_now(self) -> float:
        """The age limit [s] now: the declared one, raised to ``stale_periods`` measured periods up to ``max_limit``."""
        period = self.measured_period
        if self.max_limit <= 0 or period is None:
            return self.limit
        return max(self.limit, min(self.max_limit, self.stale_periods * period))

    def age(self, now: float) -> float | None:
        """Age [s] of the newest accepted sample at ``now`` (our clock), None before one."""
        return None if self._t is None else now - self._t

    def stale(self, now: float) -> str:
        """Why this topic is stale at ``now`` ("" when fresh; "missing" counts as stale)."""
        age = self.age(now)
        if age is None:
            return f"{self.name}: no sample yet"
        limit = self.limit_now()
        if not age <= limit:
            return f"{self.name} {1e3 * age:.0f} ms old > {1e3 * limit:.0f} ms"
        return ""


def first_stale(clocks: "list[TopicClock]", now: float) -> str:
    """The stale detail of the first stale topic of ``clocks`` at ``now``, "" when all are fresh."""
    for c in clocks:
        why = c.stale(now)
        if why:
            return why
    return ""
