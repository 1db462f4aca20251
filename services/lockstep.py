"""The lockstep clock's barrier, the plant's side: whether every participant has answered state ``k``; its
scheduler, the policy's side: when to answer ``k`` and how; and :func:`quiet`, the one rule both sides use to
tell whether a provisional command stands.

Under ``--clock lockstep`` the plant publishes state ``k`` and steps only once each participant it counts
(:class:`services.roster.Roster`: the ``lockstep/<role>`` tokens) has answered ``k``: the ``policy`` with an
``impedance`` command whose ``state_seq`` is ``k``, the ``teacher`` with a ``hand`` (and its ``feedback``).
A policy may answer before the teacher has (:mod:`services.roster`, "Who answers whom"): a *provisional*
command (``if_quiet`` set: the ``buttons_seq`` it assumed) stands for the policy's answer once the teacher's
feedback to ``k`` is quiet -- zero translation and rotation with that ``buttons_seq``; otherwise the barrier waits for the
command that stands.

:class:`Barrier` is pure (no Zenoh, no clock): the plant service feeds it what arrives (:meth:`Barrier.command`,
:meth:`Barrier.feedback`, :meth:`Barrier.hand`) and asks :meth:`Barrier.answers` with the participants present;
the caller serialises the calls (the plant holds its lock). Answers to states before ``k`` are dropped once
``k`` is answered.

:class:`Scheduler` is pure too (no Zenoh; the caller's clock comes in as ``now``): the policy server feeds it
the states, feedback and buttons in arrival order and does what each :class:`Decision` says (send a
provisional command, make the quiet tick, make a standing tick, repeat the last command, wait).

:class:`Answerer` is the third side, the teacher's, pure as well (no Zenoh, no clock): which states the
scripted teacher's process answers (every one under lockstep, the newest under realtime), and with which
``buttons``, ``hand`` and ``feedback``, in that order; a state published again gets the same answer.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any, Iterable, Mapping

#: one command as the barrier keeps it: the decoded ``impedance`` message and its index (commands received
#: so far when it came, the hold policy's numbering)
Indexed = tuple[Mapping[str, Any], int]


def quiet(feedback: Mapping[str, Any], assumed: int) -> bool:
    """The teacher's ``feedback`` is what a provisional command assumed: its ``buttons_seq`` is ``assumed`` (the
    command's ``if_quiet``) and its translation and rotation are zero. The plant (:meth:`Barrier.quiet_answer`) and the policy
    (:meth:`Scheduler.next`) decide with this one rule on the same message, so they cannot disagree."""
    return feedback["buttons_seq"] == assumed and not any(
        v != 0.0 for v in (*feedback["translation"], *feedback["rotation"]))


@dataclass(frozen=True)
class Answers:
    """What :meth:`Barrier.answers` found for one state.

    done: every participant present has answered; command: the policy's answer (None: no policy present,
    or none needed), hand: the teacher's (None: no teacher present); needs_command: not done, and the
    policy's answer is among those missing (a hung policy is what the plant's lockstep timeout is for).
    """

    done: bool
    command: Indexed | None = None
    hand: Mapping[str, Any] | None = None
    needs_command: bool = False


class Barrier:
    """The answers received per state, and the rule that says when state ``k`` is answered."""

    def __init__(self) -> None:
        self._commands: dict[int, Indexed] = {}
        self._provisional: dict[int, Indexed] = {}  # commands that stand if the teacher is quiet
        self._feedback: dict[int, Mapping[str, Any]] = {}  # the teacher's feedback by the state it answers
        self._hands: dict[int, Mapping[str, Any]] = {}

    # -- what arrives -------------------------------------------------------------------------------
    def command(self, msg: Mapping[str, Any], index: int) -> None:
        """An ``impedance`` command answering ``msg["state_seq"]`` (provisional when ``if_quiet`` is set)."""
        (self._commands if msg.get("if_quiet") is None else self._provisional)[msg["state_seq"]] = (msg, index)

    def feedback(self, msg: Mapping[str, Any]) -> None:
        """The teacher's ``feedback``; a device's (``state_seq`` < 0) answers no state and is ignored."""
        if msg["state_seq"] >= 0:
            self._feedback[msg["state_seq"]] = msg

    def hand(self, msg: Mapping[str, Any]) -> None:
        """The teacher's ``hand`` answering ``msg["state_seq"]`` (the newest per state)."""
        self._hands[msg["state_seq"]] = msg

    def take_hands(self) -> dict[int, Mapping[str, Any]]:
        """Every hand received since the last call, by the state it answers (the realtime clock's use)."""
        hands, self._hands = self._hands, {}
        return hands

    # -- the rule -----------------------------------------------------------------------------------
    def quiet_answer(self, k: int) -> Indexed | None:
        """The provisional command for state ``k`` if the teacher's feedback to ``k`` is in and quiet (zero, with
        the ``buttons_seq`` the command assumed), else None."""
        prov, fb = self._provisional.get(k), self._feedback.get(k)
        return prov if prov is not None and fb is not None and quiet(fb, prov[0]["if_quiet"]) else None

    def answers(self, k: int, present: Iterable[str]) -> Answers:
        """Whether state ``k`` is answered by every role ``present`` (``policy``, ``teacher``; others only join).
        When it is, its answers are taken and every answer to a state up to ``k`` is forgotten."""
        present = set(present)
        quiet = self.quiet_answer(k) if "teacher" in present and k not in self._commands else None
        need_cmd = "policy" in present and k not in self._commands and quiet is None
        need_hand = "teacher" in present and k not in self._hands
        if need_cmd or need_hand:
            return Answers(False, needs_command=need_cmd)
        cmd, hand = self._commands.pop(k, None) or quiet, self._hands.pop(k, None)
        self._commands = {s: c for s, c in self._commands.items() if s > k}
        self._hands = {s: h for s, h in self._hands.items() if s > k}
        self._provisional = {s: c for s, c in self._provisional.items() if s > k}
        self._feedback = {s: f for s, f in self._feedback.items() if s > k}
        return Answers(True, cmd, hand)


class Step(Enum):
    """What the policy does next under lockstep (:meth:`Scheduler.state`, :meth:`Scheduler.next`)."""

    WAIT = "wait"  # nothing until more arrives (a state, the teacher's answer, its buttons, a participant)
    REPEAT = "repeat"  # the plant published the state answered last again: send the same command again
    PROVISIONAL = "provisional"  # send the command for ``state`` as if the teacher were quiet (if_quiet=assumed)
    QUIET = "quiet"  # make the tick the provisional command assumed (no buttons, no feedback); send nothing
    TICK = "tick"  # apply ``feedback`` and ``buttons`` to ``state`` and send the command that stands


@dataclass(frozen=True)
class Decision:
    """One step of the policy, with what it acts on.

    state: the state it answers; feedback, buttons: what :attr:`Step.TICK` applies (the teacher's feedback to
    ``state`` first, then devices' in arrival order); assumed: :attr:`Step.PROVISIONAL`'s ``buttons_seq``;
    unseen: participants the state lists that the caller had not seen when the wait for them ran out.
    """

    step: Step
    state: Mapping[str, Any] | None = None
    feedback: tuple[Mapping[str, Any], ...] = ()
    buttons: tuple[Mapping[str, Any], ...] = ()
    assumed: int | None = None
    unseen: frozenset[str] = frozenset()


_WAIT = Decision(Step.WAIT)


class Scheduler:
    """The policy's side: which state to answer, when, and with a provisional or a standing command.

    The policy server feeds it the lockstep messages in arrival order (:meth:`state`, :meth:`feedback` with
    the teacher's ``state_seq`` >= 0 or a device's < 0, :meth:`buttons`) and acts on each :class:`Decision`
    it gets, calling :meth:`next` until it says :attr:`Step.WAIT`. The rules (:mod:`services.roster`, "Who
    answers whom"): each state ``k`` is answered once, after the participants it lists are seen (or
    ``wait_s`` [s] of the caller's clock have passed); with a teacher, after its feedback to ``k`` and the
    buttons that feedback counts (``buttons_seq``) are in. ``parallel``: meanwhile a provisional command
    goes out at once, unless buttons or a device's feedback wait to be applied or the caller is ``busy``;
    it assumes the ``buttons_seq`` last applied from the teacher's source. If the feedback to ``k`` is
    :func:`quiet` for it, the tick is the quiet one it assumed (buttons and corrections from others wait for
    the next tick); otherwise it applies the feedback and the buttons and sends the command that stands. A
    state after ``k`` (later in robot time) while ``k``'s provisional command is out means the plant applied
    it: the teacher was quiet, and its feedback is still on the way.
    """

    def __init__(self, parallel: bool = True, wait_s: float = 10.0) -> None:
        self.parallel, self.wait_s = bool(parallel), float(wait_s)
        self.pending: Mapping[str, Any] | None = None  # the state to answer next
        self._seen_by = 0.0  # the caller's time by which the pending state's participants should be seen
        self._answered = -1  # the seq of the last state answered
        self._provisional: tuple[int, int] | None = None  # (state seq, buttons_seq assumed) of the one sent
        self._feedback: dict[int, Mapping[str, Any]] = {}  # the teacher's, by the state it answers
        self._unmatched: list[Mapping[str, Any]] = []  # devices' feedback (no state): applied at the next tick
        self._buttons: list[Mapping[str, Any]] = []
        self._last_buttons_seq: dict[str, int] = {}  # per source, the seq of its newest buttons message
        self.teacher_source = "scripted"  # the source of the teacher's feedback (the last one applied)

    # -- what arrives -------------------------------------------------------------------------------
    def state(self, msg: Mapping[str, Any], now: float) -> tuple[Decision, ...]:
        """A ``state`` arrived at the caller's time ``now`` [s]; what it means at once (:attr:`Step.REPEAT`, or
        the quiet tick of the state it follows), in order. Otherwise it becomes :attr:`pending`."""
        pending, prov = self.pending, self._provisional
        if msg["seq"] == self._answered:  # the plant published it again: the same answer
            return (Decision(Step.REPEAT, msg),)
        if pending is not None and msg["seq"] == pending["seq"]:
            return ()  # published again before the policy answered it: still answering
        out: tuple[Decision, ...] = ()
        if pending is not None and prov is not None and prov[0] == pending["seq"] and msg["t"] > pending["t"]:
            out = (Decision(Step.QUIET, pending),)  # the plant stepped on: it applied the provisional command
            self._answered, self._provisional = pending["seq"], None
        self.pending, self._seen_by = msg, now + self.wait_s
        return out

    def feedback(self, msg: Mapping[str, Any]) -> None:
        """A ``feedback`` (already checked as fresh): the teacher's answer to ``msg["state_seq"]``, or a device's."""
        if msg["state_seq"] >= 0:
            self._feedback[msg["state_seq"]] = msg
        else:
            self._unmatched.append(msg)

    def buttons(self, msg: Mapping[str, Any]) -> None:
        """A ``buttons`` message: applied at the next standing tick."""
        self._buttons.append(msg)
        self._last_buttons_seq[msg["source"]] = msg["seq"]

    # -- the rule -----------------------------------------------------------------------------------
    def next(self, now: float, unseen: frozenset[str] = frozenset(), teacher: bool = False,
             busy: bool = False) -> Decision:
        """The next step for the pending state at the caller's time ``now`` [s]. ``unseen``: the participants
        the pending state lists that the caller has not seen; ``teacher``: a teacher takes part; ``busy``: the
        caller has something of its own to do first at this tick (no provisional command)."""
        state = self.pending
        if state is None or (unseen and now < self._seen_by):
            return _WAIT
        k = state["seq"]
        fb, prov = self._feedback.get(k), self._provisional
        if teacher:
            if fb is None and (prov is None or prov[0] != k):
                self._provisional = None
                if self.parallel and not self._buttons and not self._unmatched and not busy:
                    assumed = self._last_buttons_seq.get(self.teacher_source, -1)
                    self._provisional = (k, assumed)
                    return Decision(Step.PROVISIONAL, state, assumed=assumed, unseen=unseen)
            if fb is None or self._last_buttons_seq.get(fb["source"], -1) < fb["buttons_seq"]:
                return _WAIT  # the teacher's answer to k, or the buttons it counts, are still on the way
            self.teacher_source = fb["source"]
        self._feedback = {s: f for s, f in self._feedback.items() if s > k}
        prov = self._provisional
        if teacher and prov is not None and prov[0] == k and quiet(fb, prov[1]):
            out = Decision(Step.QUIET, state, unseen=unseen)  # the plant applies the provisional command
        else:
            out = Decision(Step.TICK, state, (*([fb] if fb else []), *self._unmatched), tuple(self._buttons),
                           unseen=unseen)
            self._unmatched, self._buttons = [], []
        self._answered, self.pending, self._provisional = k, None, None
        return out


class Act(Enum):
    """What the teacher does with a state (:meth:`Answerer.state`)."""

    ANSWER = "answer"  # act on ``state`` (the person's step) and send what :meth:`Answerer.reply` makes of it
    REPEAT = "repeat"  # the plant published the state answered last again: send the same hand and feedback again


@dataclass(frozen=True)
class Cue:
    """What :meth:`Answerer.state` says about one state: ``act`` on ``state``; :attr:`Act.REPEAT`'s ``hand``
    and ``feedback`` are the messages already sent in answer to it."""

    act: Act
    state: Mapping[str, Any]
    hand: Mapping[str, Any] | None = None
    feedback: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class Reply:
    """The teacher's answer to one state, in the order it goes out: ``buttons`` first (None: no button pressed),
    then ``hand``, then ``feedback``, whose ``buttons_seq`` counts the buttons before it."""

    buttons: Mapping[str, Any] | None
    hand: Mapping[str, Any]
    feedback: Mapping[str, Any]


class Answerer:
    """The teacher's side: which states it answers, and with which messages.

    ``lockstep``: the teacher holds a ``lockstep/teacher`` token and answers every state ``k`` once, in
    order, after it has seen the participants ``k`` lists (the caller's :meth:`services.roster.Roster.wait_for`,
    bounded); its ``hand`` and ``feedback`` carry ``state_seq`` = ``k``, so the plant's :class:`Barrier`
    counts them for ``k``. A state published again (the same ``seq`` as the one answered last: an answer may
    have been lost) gets the same hand and feedback again, and the person does not act twice on one moment.
    Realtime (``lockstep`` False): only the newest of the states waiting is answered, with ``state_seq`` -1
    (the answer is to no state in particular), and nothing is kept.

    Every answer (:meth:`reply`) is buttons (when the person presses one), then hand, then feedback, whose
    ``buttons_seq`` is the seq of the last buttons message sent, this answer's included; so the policy's
    :class:`Scheduler` knows which buttons the feedback counts, and a person who does nothing sends a
    feedback that is :func:`quiet` for the ``buttons_seq`` the policy applied last.

    Pure (no Zenoh, no clock): the teacher's process feeds it the states and the person's actions and sends
    what it says.
    """

    def __init__(self, lockstep: bool) -> None:
        self.lockstep = bool(lockstep)
        self.last_buttons_seq = -1  # the seq of the last buttons message sent (-1: none yet)
        self._answered: tuple[int, Mapping[str, Any], Mapping[str, Any]] | None = None  # (seq, hand, feedback)

    def pick(self, waiting: Iterable[Mapping[str, Any]]) -> tuple[Mapping[str, Any], ...]:
        """The states to pass to :meth:`state`, in order, of those that arrived (oldest first): every one under
        lockstep, the newest only under realtime."""
        waiting = tuple(waiting)
        return waiting if self.lockstep else waiting[-1:]

    def state(self, msg: Mapping[str, Any]) -> Cue:
        """What to do with the state ``msg``: answer it, or repeat the answer already given to it."""
        done = self._answered
        if self.lockstep and done is not None and done[0] == msg["seq"]:
            return Cue(Act.REPEAT, msg, done[1], done[2])
        return Cue(Act.ANSWER, msg)

    def reply(self, state: Mapping[str, Any], *, event: str, translation: Iterable[float],
              rotation: Iterable[float], hand: Mapping[str, Any], next_buttons_seq: int) -> Reply:
        """The answer to ``state`` of a person who acted so: a button ``event`` ("none": no button), a
        SpaceNavigator ``translation`` [m] (3,) and ``rotation`` [rad] (3,), the virtual ``hand`` (its fields:
        active, target, stiffness, damping, action). ``next_buttons_seq`` is the seq the buttons sender gives
        its next message (:attr:`services.session.Sender.seq`): the feedback counts it when a button is pressed."""
        k = int(state["seq"]) if self.lockstep else -1
        t = float(state["t"])
        buttons = None
        if event != "none":
            buttons = {"t": t, "state_seq": k, "buttons": 0, "event": event, "source": "scripted"}
            self.last_buttons_seq = int(next_buttons_seq)
        hand_msg = {"t": t, "state_seq": k, **hand}
        feedback = {"t": t, "state_seq": k, "translation": list(translation), "rotation": list(rotation),
                    "source": "scripted", "buttons_seq": self.last_buttons_seq}
        if self.lockstep:  # the plant applies one hand per state, so a repeat cannot act twice
            self._answered = (k, hand_msg, feedback)
        return Reply(buttons, hand_msg, feedback)
