"""The lockstep clock's barrier, the plant's side: whether every participant has answered state ``k``; and
:func:`quiet`, the one rule both sides use to tell whether a provisional command stands.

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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Mapping

#: one command as the barrier keeps it: the decoded ``impedance`` message and its index (commands received
#: so far when it came, the hold policy's numbering)
Indexed = tuple[Mapping[str, Any], int]


def quiet(feedback: Mapping[str, Any], assumed: int) -> bool:
    """The teacher's ``feedback`` is what a provisional command assumed: its ``buttons_seq`` is ``assumed`` (the
    command's ``if_quiet``) and its translation and rotation are zero. The plant (:meth:`Barrier.quiet_answer`) and the policy
    server (``services.policy.server``) decide with this one rule on the same message, so they cannot disagree."""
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
