"""The teacher ↔ analysis contract: the names of the notes a teacher makes and the record of a round.

A scripted teacher's notes reach the analysis as events ``(t, "teacher", name, detail)`` in the recording
(from the logger's MCAP file or an in-process trace). :class:`Note` names every one of them; the
analyses look events up by these members, never by string literals. The policy's own events (the
policy server's, by :class:`PolicyEvent`) come from ``services.policy.teaching``.

A finished round is a :class:`RoundRecord` (a task's teacher subclasses it with what it saw): the
teacher keeps the objects, the note ``round_finished`` carries :meth:`RoundRecord.to_dict`, and the
analysis reads it back with :meth:`RoundRecord.from_dict` of the same subclass.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum
from typing import Any, TypeVar

from ilosa.errors import ConfigError


class Note(str, Enum):
    """Every note a scripted teacher makes (the event's ``name``); its detail is named beside it."""

    DEMONSTRATION_STARTED = "demonstration_started"    # {} or {"demo": k} or {"persona": {...}}
    DEMONSTRATION_RETRY = "demonstration_retry"        # {"retry": k}: the peg caught on the edge
    DEMONSTRATION_FINISHED = "demonstration_finished"  # the task's plan or {"demo": k} / {"retries", "depth"}
    ROUND_STARTED = "round_started"                    # {"round": k, ...}
    ROUND_FINISHED = "round_finished"                  # RoundRecord.to_dict()
    SESSION_FINISHED = "session_finished"              # {"rounds": k, "success": bool, ...}
    GOAL_PRESSED = "goal_pressed"                      # {"depth": m}
    PUSH = "push"                                      # {"kind", "messages", "depth", "lateral_mm"}
    OBSTACLE_PLACED = "obstacle_placed"                # {"round", "obstacle_y", "obstacle_z_max"}
    REMOVAL_STARTED = "removal_started"
    BOX_REMOVED = "box_removed"                        # {"box_pos_seen", "progress"}
    REMOVAL_FINISHED = "removal_finished"              # {"removed_t", "ended"}
    DISTURBANCE_STARTED = "disturbance_started"
    DISTURBED_RUN_FINISHED = "disturbed_run_finished"  # {"duration_s": s}

    def __str__(self) -> str:
        return self.value


class PolicyEvent(str, Enum):
    """The policy server's events an analysis reads (emitted by :class:`services.policy.teaching.TeachingSession`)."""

    RECORDING_STARTED = "recording_started"
    RECORDING_STOPPED = "recording_stopped"
    TRAINED = "trained"                      # {"n_points", "hyperparameters", ...}
    EXECUTING_STARTED = "executing_started"  # {"n_points"}
    EXECUTING_STOPPED = "executing_stopped"  # {"n_points"}
    GOAL_MARKED = "goal_marked"

    def __str__(self) -> str:
        return self.value


#: the event sources of a recording
TEACHER, POLICY = "teacher", "policy"

R = TypeVar("R", bound="RoundRecord")


@dataclass(frozen=True)
class RoundRecord:
    """One finished round as the teacher saw it.

    round: its number from 1; feedback: did the person give any input (device messages or the goal
    label); success: the task's own test of what the person saw at the end; ended: why it ended
    (e.g. "settled", "timeout").
    """

    round: int
    feedback: bool
    success: bool
    ended: str

    def to_dict(self) -> dict[str, Any]:
        """The record as the note's JSON-able detail: every field, in declaration order."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def of(cls: type[R], record: "RoundRecord | dict[str, Any]") -> R:
        """``record`` itself if it is one of ``cls`` (a teacher's own), else read back from a note's detail."""
        return record if isinstance(record, cls) else cls.from_dict(record)

    @classmethod
    def from_dict(cls: type[R], detail: dict[str, Any]) -> R:
        """The record back from a note's detail; ConfigError naming what is missing or unknown."""
        names = {f.name for f in dataclasses.fields(cls)}
        required = {f.name for f in dataclasses.fields(cls)
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
        missing, unknown = required - set(detail), set(detail) - names
        if missing or unknown:
            raise ConfigError(f"{cls.__name__} detail {sorted(detail)}: missing {sorted(missing)}, "
                              f"unknown {sorted(unknown)}; fields: {sorted(names)}")
        return cls(**detail)
