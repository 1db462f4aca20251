"""A person who runs a learned unplug policy and pushes the arm around (paper §IV, Table II).

It presses execute, lets the arm start, switches the random disturbance on (N(10, 5) N per axis,
re-drawn every 0.2 s by the plant), keeps it on for ``duration_s`` of robot time, then notes the end
of the disturbed run and stops. It gives no feedback: the point is what the policy does by itself.
"""

from __future__ import annotations

from dataclasses import dataclass

from ilosa.errors import ConfigError

from ..contract import Note, RoundRecord
from ..teacher import HandCommand, Teacher, TeacherAction


@dataclass(frozen=True)
class DisturbanceConfig:
    """settle_s: wait after execute before the disturbance starts; duration_s: disturbed time [s]."""

    settle_s: float = 0.5
    duration_s: float = 10.0
    seed: int = 0
    max_rounds: int = 1

    def __post_init__(self) -> None:
        if not (self.settle_s >= 0 and self.duration_s > 0):
            raise ConfigError("DisturbanceConfig needs settle_s >= 0 and duration_s > 0")


@dataclass(frozen=True)
class DisturbedRound(RoundRecord):
    """The one disturbed execution (no feedback: the policy alone)."""


class DisturbedExecution(Teacher):
    """The person of the disturbance run: execute, switch the disturbance on, note the end, stop."""

    Config = DisturbanceConfig
    task = "disturbance"

    def __init__(self, scene: dict, config: DisturbanceConfig = DisturbanceConfig()) -> None:
        if scene.get("goal") is None:
            raise ConfigError("the disturbance run needs a scene with a goal")
        super().__init__(config)

    def step(self, obs: dict) -> TeacherAction:
        t = float(obs["t"])
        c = self.cfg
        if self.phase == "start":
            self.round = 1
            self._goto("executing", t)
            return TeacherAction(event="execute", note=Note.ROUND_STARTED, note_detail={"round": 1})
        if self.phase == "executing" and t - self.phase_t >= c.settle_s:
            self._goto("disturbed", t)
            return TeacherAction(hand=HandCommand(action="disturbance_on"), note=Note.DISTURBANCE_STARTED)
        if self.phase == "disturbed" and t - self.phase_t >= c.duration_s:
            self.rounds.append(DisturbedRound(round=1, feedback=False, success=True, ended="disturbed_run_finished"))
            self.finished, self.success = True, True
            self._goto("done", t)
            return TeacherAction(event="stop", hand=HandCommand(action="disturbance_off"),
                                 note=Note.DISTURBED_RUN_FINISHED, note_detail={"duration_s": c.duration_s})
        return TeacherAction()
