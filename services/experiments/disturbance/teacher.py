"""A person who runs a learned unplug policy and pushes the arm around (paper §IV, Table II).

It presses execute, lets the arm start, switches the random disturbance on (N(10, 5) N per axis,
re-drawn every 0.2 s by the plant), keeps it on for ``duration_s`` of robot time, then notes the end
of the disturbed run and stops. It gives no feedback: the point is what the policy does by itself.
"""

from __future__ import annotations

from dataclasses import dataclass

from ilosa.errors import ConfigError

from ..teacher import HandCommand, TeacherAction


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


class DisturbedExecution:
    """The person of the disturbance run: execute, switch the disturbance on, note the end, stop."""

    Config = DisturbanceConfig
    task = "disturbance"

    def __init__(self, scene: dict, config: DisturbanceConfig = DisturbanceConfig()) -> None:
        if scene.get("goal") is None:
            raise ConfigError("the disturbance run needs a scene with a goal")
        self.cfg = config
        self.phase, self.phase_t = "start", 0.0
        self.finished = self.success = False
        self.rounds: list[dict] = []

    def step(self, obs: dict) -> TeacherAction:
        t = float(obs["t"])
        c = self.cfg
        if self.phase == "start":
            self.phase, self.phase_t = "executing", t
            return TeacherAction(event="execute", note="round_started", note_detail={"round": 1})
        if self.phase == "executing" and t - self.phase_t >= c.settle_s:
            self.phase, self.phase_t = "disturbed", t
            return TeacherAction(hand=HandCommand(action="disturbance_on"), note="disturbance_started")
        if self.phase == "disturbed" and t - self.phase_t >= c.duration_s:
            self.phase, self.finished, self.success = "done", True, True
            self.rounds.append({"round": 1, "feedback": False, "ended": "disturbed_run_finished"})
            return TeacherAction(event="stop", hand=HandCommand(action="disturbance_off"),
                                 note="disturbed_run_finished", note_detail={"duration_s": c.duration_s})
        return TeacherAction()

