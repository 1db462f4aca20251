"""Who takes part in the lockstep clock, as one process sees it: the ``lockstep/<role>`` liveliness tokens.

Why a participant waits for the others before it acts. Zenoh routes a sample to the subscribers that
its *sender* knows of when it sends it. A participant declares its subscribers first and its
``lockstep/<role>`` token after them (:mod:`services.runtime`), and a session sends its declarations
down each link in order, so a process that has seen a participant's token has already taken in that
participant's subscribers. The plant counts its participants from the tokens *it* sees, which says
nothing about whether the policy has heard of the logger yet: on a loaded machine the policy sent
``recording_started`` 7 ms after the logger declared itself, before the logger's subscriber had
reached it, and the demo's recording held no demonstration (demo time 0 s).

So under lockstep the plant lists in every state the participants it counts (``participants``, comma
separated), and a service answering a state acts on it only once it has seen each listed token
itself (:meth:`Roster.missing`), waiting at most a bounded time. No Zenoh here beyond the Node's
liveliness watch.

Who answers whom. The teacher answers state ``k`` with its buttons, a ``hand`` and a ``feedback`` (which
carries ``buttons_seq``, the seq of its last buttons message); the policy's command for ``k`` depends on
them. So that the two answer in parallel, not one after the other, the policy sends at once (before the
teacher's answer is in) the command it would send if that answer were *quiet*: zero feedback and
``buttons_seq`` equal to the last one it has applied (``if_quiet``), and only if nothing else waits to be
applied. The plant hears the teacher's feedback too and applies that provisional command when the
feedback to ``k`` is quiet; the policy then makes the very tick it assumed (buttons and corrections from
anyone else that came meanwhile wait for the next tick) and sends nothing more. Otherwise the policy
applies the feedback and buttons and sends the command that stands, which the plant waits for. Both
sides decide with the same two fields of the same message, so they cannot disagree, and every number
is the serial path's.
"""

from __future__ import annotations

import threading
from typing import Callable

from .session import Node

#: longest wall time a service waits for the participants a state lists to be seen, before it acts anyway [s]
PARTICIPANT_WAIT_S = 10.0


def listed(state: dict) -> frozenset[str]:
    """The participants a state names (its optional ``participants`` field; empty under realtime)."""
    text = state.get("participants") or ""
    return frozenset(r for r in text.split(",") if r)


class Roster:
    """The set of ``lockstep/<role>`` tokens this process sees, kept current from Zenoh's threads.

    ``on_change(role, alive)``: called after each change (for example to wake the service's loop).
    """

    def __init__(self, node: Node, on_change: Callable[[str, bool], None] | None = None) -> None:
        self._keys = node.keys
        self._present: set[str] = set()
        self._left: set[str] = set()
        self._changed = threading.Condition()
        self._on_change = on_change
        node.watch_liveliness(node.keys.lockstep_all, self._on_token)

    def _on_token(self, key: str, alive: bool) -> None:
        role = self._keys.last_chunk(key)
        with self._changed:
            if alive:
                self._present.add(role)
            else:
                self._present.discard(role)
                self._left.add(role)
            self._changed.notify_all()
        if self._on_change is not None:
            self._on_change(role, alive)

    def present(self) -> frozenset[str]:
        with self._changed:
            return frozenset(self._present)

    def has_left(self, role: str) -> bool:
        """Whether ``role``'s token was seen to go (it may be back since)."""
        with self._changed:
            return role in self._left

    def missing(self, state: dict) -> frozenset[str]:
        """The participants ``state`` lists whose tokens this process has not seen (yet)."""
        with self._changed:
            return listed(state) - self._present

    def wait_for(self, state: dict, timeout_s: float) -> frozenset[str]:
        """Wait until every participant ``state`` lists is seen, at most ``timeout_s`` [s]; returns the missing."""
        with self._changed:
            self._changed.wait_for(lambda: listed(state) <= self._present, timeout=timeout_s)
            return listed(state) - self._present
