"""What every scripted person shares: how they act, what they see, and what they note.

A teacher sees only what a person could see: the robot's motion (TCP position and velocity), the scene's
visible task state and the time; it never reads the policy. It acts only as a person would, through a
:class:`TeacherAction` per observation: a button event (record, train, execute, stop, goal), a
SpaceNavigator message (an attractor increment [m] at the device's rate, ``feedback_hz``) and, in
simulation, the virtual hand (:class:`HandCommand`, a spring-damper pulling the TCP toward a target, and
scene actions by name). Its notes (:class:`~services.experiments.contract.Note`) become events the
analysis reads; each finished round is one typed :class:`~services.experiments.contract.RoundRecord`.

:class:`Teacher` owns what all of them repeat: the phase clock, the reaction-delay view
(:class:`DelayedView`), hand commands, device messages and bursts (one message per device period), the
round log, the end of the session, and the stopping rule every task shares (:meth:`Teacher.judge`): like a
person, a scripted teacher corrects nothing while the task's visible success criterion holds. Every step is a pure function of the observations and the
teacher's configuration, so a lockstep run with a seed is repeatable.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Any, ClassVar, Iterable

import numpy as np

from ilosa.errors import ConfigError

from .contract import Note, RoundRecord


def require_positive(config: object, names: tuple[str, ...]) -> None:
    """ConfigError naming the first field of ``config`` among ``names`` that is not > 0."""
    for name in names:
        if not getattr(config, name) > 0:
            raise ConfigError(f"{type(config).__name__}.{name}={getattr(config, name)} must be > 0")


@dataclass(frozen=True)
class HandCommand:
    """The virtual hand in simulation: a spring-damper pulling the TCP toward ``target`` (3,) [m].

    stiffness in N/m, damping in N·s/m; ``action`` is a scene action by name ("none", "reset", ...).
    """

    active: bool = False
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    stiffness: float = 0.0
    damping: float = 0.0
    action: str = "none"


@dataclass(frozen=True)
class TeacherAction:
    """What the teacher does in one tick: a button event, a feedback increment [m] (3,), a rotation [rad] (3,),
    the hand, a note.

    ``note`` is a :class:`~services.experiments.contract.Note` (stored as its plain name, the event's name
    on the wire) or ""; ``note_detail`` its JSON-able detail.
    """

    event: str = "none"
    feedback: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    hand: HandCommand = field(default_factory=HandCommand)
    note: str = ""
    note_detail: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "note", str(self.note.value if isinstance(self.note, Note) else self.note))


def polyline_point(points: np.ndarray, s: float) -> tuple[np.ndarray, bool]:
    """The point at arc length ``s`` [m] along ``points`` (k, 3); also whether the end was reached."""
    seg = np.diff(points, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    for p0, d, ln in zip(points[:-1], seg, lengths):
        if s <= ln:
            return p0 + d * (s / ln if ln > 0 else 0.0), False
        s -= ln
    return points[-1].copy(), True


class DelayedView:
    """What a person sees now: the observation of ``delay_s`` [s] ago (perception and reaction delay).

    :meth:`see` keeps every observation ``(t, ...)`` of the last ``delay_s + memory_s`` [s] and returns the
    newest one at least ``delay_s`` old (the oldest kept while none is that old). ``oldest`` is the start
    of the memory, for judging a motion over ``memory_s``.
    """

    def __init__(self, delay_s: float, memory_s: float = 0.0) -> None:
        self.delay_s, self.memory_s = delay_s, memory_s
        self._kept: collections.deque = collections.deque()

    def clear(self) -> None:
        self._kept.clear()

    def __len__(self) -> int:
        return len(self._kept)

    @property
    def oldest(self) -> tuple:
        return self._kept[0]

    def see(self, t: float, *observed: Any) -> tuple:
        """Keep ``(t, *observed)``; return the tuple the person acts on now."""
        kept = self._kept
        kept.append((t, *observed))
        horizon = t - self.delay_s - self.memory_s if self.memory_s else t - self.delay_s
        while len(kept) > 1 and kept[1][0] <= horizon:
            kept.popleft()
        if not self.memory_s:
            return kept[0]
        i = 0
        while i + 1 < len(kept) and kept[i + 1][0] <= t - self.delay_s:
            i += 1
        return kept[i]


class Teacher:
    """A scripted person; subclasses implement :meth:`step` and set :attr:`Config` and :attr:`task`.

    The configuration ``cfg`` is a frozen dataclass with at least ``feedback_hz`` [Hz] (the device's
    message rate), ``device_scale`` [m] (increment at full deflection), ``hand_stiffness`` [N/m] and
    ``hand_damping`` [N·s/m] where the teacher uses the device or the hand.
    Public state the services read: ``finished``, ``success``, ``rounds`` (the finished rounds' records).

    The stopping rule: each tick a subclass tells :meth:`judge` whether its task's visible success
    criterion holds on what the person sees (unplug: goal labelled, plug out, arm within ``accept_radius``
    of the goal; box: the box within ``accept_radius`` of the goal along the push axis; insert: the peg in
    as far as this person wants it). While it holds, :meth:`may_correct` is False, :meth:`send` sends no
    device message (it returns an empty action and logs nothing) and a queued burst is dropped: the person
    lets go of the cap and watches the task settle.
    """

    Config: ClassVar[type]
    task: ClassVar[str] = ""

    def __init__(self, config: Any) -> None:
        self.cfg = config
        self.phase, self.phase_t = "start", 0.0
        self.round = 0
        self.rounds: list[RoundRecord] = []
        self.finished = False
        self.success = False
        self.burst: collections.deque = collections.deque()  # device messages still to send, one a period
        self.round_messages: list[tuple[float, tuple[float, float, float]]] = []  # (t, increment) this round
        self._last_message_t = -np.inf
        self.task_done = False  # the task's visible success criterion, as last judged (see judge)

    def step(self, obs: dict) -> TeacherAction:
        """One observation (``t`` [s], ``tcp_pos`` (3,), ``twist`` (6,), ``task`` dict) → what the person does."""
        raise NotImplementedError

    # -- the phase clock ---------------------------------------------------------------------------------
    def _goto(self, phase: str, t: float) -> None:
        self.phase, self.phase_t = phase, t

    # -- the hand ------------------------------------------------------------------------------------------
    def hand(self, target: Iterable[float], action: str = "none") -> HandCommand:
        """The person's hand on the robot, pulling toward ``target`` (3,) [m] with the configured grip."""
        return HandCommand(True, tuple(float(a) for a in target), self.cfg.hand_stiffness, self.cfg.hand_damping,
                           action)

    # -- the stopping rule ---------------------------------------------------------------------------------
    def judge(self, done: bool) -> bool:
        """Note whether the task's visible success criterion holds now; returns it.

        While it holds the person corrects nothing: a queued burst is dropped, :meth:`send` sends no message
        and :meth:`may_correct` is False. A teacher that never calls this never stops for this reason.
        """
        self.task_done = bool(done)
        if self.task_done:
            self.burst.clear()
        return self.task_done

    def may_correct(self) -> bool:
        """May the person correct now, i.e. does the task's visible success criterion not hold?"""
        return not self.task_done

    # -- the device ----------------------------------------------------------------------------------------
    def device_ready(self, t: float) -> bool:
        """Is a device period over since the last message (the device sends at most ``feedback_hz``)?"""
        return t - self._last_message_t >= 1.0 / self.cfg.feedback_hz - 1e-9

    def send(self, t: float, increment: Iterable[float]) -> TeacherAction:
        """One device message of ``increment`` (3,) [m] at robot time ``t``, logged in this round's messages.

        While the task is judged done (:meth:`judge`) nothing is sent or logged: an empty action.
        """
        if self.task_done:
            return TeacherAction()
        v = tuple(float(a) for a in increment)
        self._last_message_t = t
        self.round_messages.append((t, v))
        return TeacherAction(feedback=v)

    def queue_burst(self, messages: Iterable[Iterable[float]]) -> None:
        """Messages to send one per device period (:meth:`send_queued`)."""
        self.burst.extend(messages)

    def send_queued(self, t: float) -> TeacherAction | None:
        """The next queued message if a device period is over, else None (also None when nothing is queued)."""
        if self.burst and self.device_ready(t):
            return self.send(t, self.burst.popleft())
        return None

    # -- rounds and the session ---------------------------------------------------------------------------
    def new_round(self) -> None:
        """Forget the last round's messages, any burst not sent and the last judgement of the task."""
        self.burst.clear()
        self.task_done = False
        self.round_messages = []

    def finish_round(self, t: float, record: RoundRecord) -> TeacherAction:
        """Log a finished round and stop the robot (note ``round_finished`` with the record)."""
        self.rounds.append(record)
        self._goto("round_end", t)
        return TeacherAction(event="stop", note=Note.ROUND_FINISHED, note_detail=record.to_dict())

    def next_round(self, t: float) -> TeacherAction:
        """After a round: end the session in success if the last round succeeded without feedback, in failure
        after ``cfg.max_rounds`` rounds, else start the next round from a reset scene (phase ``round_reset``,
        note ``round_started``; ``round_feedback`` cleared)."""
        last = self.rounds[-1] if self.rounds else None
        if last is not None and last.success and not last.feedback:
            return self.finish_session(t, True)
        if self.round >= self.cfg.max_rounds:
            return self.finish_session(t, False)
        self.round += 1
        self.round_feedback = False
        self._goto("round_reset", t)
        return TeacherAction(hand=HandCommand(action="reset"), note=Note.ROUND_STARTED,
                             note_detail={"round": self.round})

    def finish_session(self, t: float, success: bool, **detail: Any) -> TeacherAction:
        """The session is over (note ``session_finished`` with the rounds, success and ``detail``)."""
        self.finished, self.success = True, bool(success)
        self._goto("done", t)
        return TeacherAction(note=Note.SESSION_FINISHED,
                             note_detail={"rounds": self.round, "success": self.success, **detail})
