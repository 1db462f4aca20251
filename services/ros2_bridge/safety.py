"""The bridge's watch on the ROS side: per-topic freshness with header stamps, and the robot's mode and errors.

The command shaping itself (orientation and position bounds, stiffness rate limits, the hold at the
measured pose or nothing) is shared with every real-arm backend and lives in
:mod:`services.plant.shaping`; its names are re-exported here for the bridge. What is the ROS
bridge's own is :class:`StateWatch`:

- one :class:`services.plant.freshness.TopicClock` per state topic of the profile, with the
  topic's own ``rate_hz`` (:func:`services.plant.freshness.age_limit`) and its header stamps
  against the estimated robot clock: :meth:`StateWatch.stale` names the first stale topic;
- when the profile has ``state.robot_state`` (franka_ros2's ``FrankaRobotState``), the newest
  sample's ``robot_mode`` and ``current_errors`` (:mod:`.franka_msgs`): :meth:`StateWatch.fault`
  says why the robot cannot be commanded, and the bridge latches the shared ``plant_fault`` hold
  with ``robot_error: <why>`` for as long as it lasts (then a resume and a fresh command release it).

Pure: times are passed in (our monotonic clock [s]); the caller serialises the calls.
"""

from __future__ import annotations

from typing import Iterable

from ..plant.freshness import TopicClock, age_limit, first_stale
from ..plant.shaping import (Command, Measured, Output, SafetyLimits, Stiffness, decide, decode_command,
                             orientation_offset, rate_limit)
from .profiles import Profile

__all__ = ["StateWatch", "SafetyLimits", "Measured", "Command", "Output", "Stiffness", "decide", "decode_command",
           "orientation_offset", "rate_limit"]


class StateWatch:
    """Freshness of each of ``roles`` under ``profile`` and ``limits``, and the robot's fault if any."""

    def __init__(self, profile: Profile, limits: SafetyLimits, roles: Iterable[str]) -> None:
        self.clocks: dict[str, TopicClock] = {}
        for role in roles:
            spec = profile.spec(role)
            if spec is not None:
                name = role.split(".", 1)[1]
                self.clocks[role] = TopicClock(name, age_limit(limits.max_state_age, spec.rate_hz,
                                                               limits.stale_periods), limits.max_clock_step,
                                               stale_periods=limits.stale_periods, max_limit=limits.max_stale_age)
        self._fault = ""

    def accept(self, role: str, t_rx: float, stamp: float) -> bool:
        """A sample of ``role`` received at ``t_rx`` with header ``stamp`` [s]; False: refused (see TopicClock)."""
        return self.clocks[role].accept(t_rx, stamp)

    def stale(self, now: float) -> str:
        """Why a watched topic is stale at ``now`` ("" when all are fresh)."""
        return first_stale(list(self.clocks.values()), now)

    def age(self, role: str, now: float) -> float | None:
        return self.clocks[role].age(now)

    def set_fault(self, why: str) -> None:
        """The robot state's verdict: "" when the robot can be commanded (see :func:`.franka_msgs.fault_text`)."""
        self._fault = why

    @property
    def fault(self) -> str:
        return self._fault

    def counters(self) -> dict[str, int]:
        """Refused samples per topic and kind (``refused_<topic>_<kind>``), and clock resyncs."""
        out: dict[str, int] = {}
        for c in self.clocks.values():
            for kind, n in c.refused.items():
                out[f"refused_{c.name}_{kind}"] = int(n)
            if c.resyncs:
                out[f"clock_resyncs_{c.name}"] = c.resyncs
        return out
