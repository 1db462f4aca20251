"""The policy server's realtime ingress: bounded slots that Zenoh's threads fill and the control thread empties.

Under the realtime clock a message never waits in an unbounded queue: the newest ``state`` replaces the one
before (the control thread answers the newest, once); a tick's ``feedback`` is at most
:data:`MAX_FEEDBACK_PER_TICK` increments, a burst beyond summed into the last one and each axis clipped to
:data:`FEEDBACK_MAX_M` when taken; a replayed feedback message is dropped (:mod:`services.policy.feedback_gate`);
at most :data:`MAX_BUTTONS_PER_TICK` button events wait for the next fresh state, one more is counted
(``buttons_dropped``) and logged. (Under lockstep every message goes through the server's inbox in order.)
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from teleop.mapping import FULL_DEFLECTION_M

from .feedback_gate import FeedbackGate
from .wake import Wake

log = logging.getLogger("ilosa.policy")

#: feedback increments applied per tick (more are summed into the last one), button events waiting per tick
#: (more are counted and dropped)
MAX_FEEDBACK_PER_TICK = 8
MAX_BUTTONS_PER_TICK = 8
#: the largest attractor increment of one message, per axis [m]: the device's full deflection (the schema's bound)
FEEDBACK_MAX_M = FULL_DEFLECTION_M


class RealtimeIngress:
    """The slots; ``on_*`` are Zenoh callbacks (any thread), :meth:`newest` and :meth:`take_inputs` the control
    thread's. ``gate`` drops replayed feedback and keeps the clock by the states; ``wake`` is set by a state."""

    def __init__(self, gate: FeedbackGate, wake: Wake) -> None:
        self._gate, self._wake = gate, wake
        self._slot = threading.Lock()
        self._state: tuple[dict, float] | None = None
        self._arrived = 0  # states arrived so far (the newest is answered once)
        self._feedback: list[np.ndarray] = []
        self._rotation: list[np.ndarray] = []  # the feedback's rotations [rad], summed as its translations are
        self._buttons: list[dict] = []
        self.feedback_coalesced = 0  # feedback messages merged into another one of the same tick
        self.buttons_dropped = 0  # button events beyond MAX_BUTTONS_PER_TICK in one tick

    def on_state(self, _key: str, msg: dict) -> None:
        with self._slot:
            self._gate.clock(msg["t"])
            self._state = (msg, time.monotonic())
            self._arrived += 1
        self._wake.set()

    def on_feedback(self, _key: str, msg: dict) -> None:
        """Rate limit: a tick applies at most MAX_FEEDBACK_PER_TICK increments; a burst beyond is summed
        into the last one (applied with each axis clipped to the schema's bound, the device's full scale).
        A replayed message (:mod:`services.policy.feedback_gate`) is dropped."""
        with self._slot:
            if not self._gate.fresh(msg):
                return
            if len(self._feedback) < MAX_FEEDBACK_PER_TICK:
                self._feedback.append(np.array(msg["translation"], dtype=float))
                self._rotation.append(np.array(msg["rotation"], dtype=float))
            else:
                self._feedback[-1] += msg["translation"]
                self._rotation[-1] += msg["rotation"]
                self.feedback_coalesced += 1

    def on_buttons(self, _key: str, msg: dict) -> None:
        with self._slot:
            if msg["event"] == "none":
                return
            if len(self._buttons) < MAX_BUTTONS_PER_TICK:
                self._buttons.append(msg)
                return
            self.buttons_dropped += 1
            n = self.buttons_dropped
        if n <= 10 or n % 100 == 0:  # never silent; a flood does not flood the log
            log.warning("button %r from %s dropped: %d already wait for the next fresh state (buttons_dropped %d)",
                        msg["event"], msg["source"], MAX_BUTTONS_PER_TICK, n)

    def newest(self) -> tuple[dict | None, float, int]:
        """The newest state, when it came (monotonic [s]) and how many states have arrived so far."""
        with self._slot:
            state, at = self._state if self._state is not None else (None, -math.inf)
            return state, at, self._arrived

    def take_inputs(self, buttons: bool = True) -> tuple[list[dict], list[dict]]:
        """This tick's feedback and (unless ``buttons`` is False: they wait for a fresh state) buttons,
        bounded in number, taken out of their slots."""
        with self._slot:
            feedback = [{"translation": np.clip(inc, -FEEDBACK_MAX_M, FEEDBACK_MAX_M),
                         "rotation": np.clip(rot, -math.pi, math.pi)} for inc, rot in zip(self._feedback, self._rotation)]
            self._feedback, self._rotation = [], []
            taken: list[dict] = []
            if buttons:
                taken, self._buttons = self._buttons, []
        return feedback, taken
