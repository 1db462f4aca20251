"""The scripted teacher as a process: plays a person through the same keys a SpaceNavigator uses.

It answers every robot ``state`` with a ``feedback`` message (zero when the
person gives none), a ``buttons`` message when a button is pressed, and in
simulation a ``hand`` message (the virtual hand of the kinesthetic
demonstration, and the scene reset between rounds). Under the lockstep clock it
holds a ``lockstep/teacher`` token, so the plant and the policy wait for its
answer to each state (the policy's provisional command goes out meanwhile, see
:mod:`services.roster`). It exits with status 0 when the session is finished
(``session_finished`` event), 1 when the task was not learned within the rounds.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

from ilosa.errors import ConfigError, IlosaError

from ..config_files import load_json_config
from ..lockstep import Act, Answerer
from ..roster import PARTICIPANT_WAIT_S, Roster
from ..runtime import Plan, service_main
from ..session import Node
from .registry import make_teacher, teachers

log = logging.getLogger("ilosa.teacher")


class TeacherService:
    """Wraps one scripted teacher; ``step`` runs on the thread calling :meth:`run`."""

    def __init__(self, node: Node, teacher, clock: str) -> None:
        self.node, self.teacher, self.clock = node, teacher, clock
        k = node.keys
        block = clock == "lockstep"
        # the answer to a state leaves at once (express: not held back to be batched)
        self.buttons = node.sender(k.teleop_buttons, "buttons", block=True, express=True)
        self.feedback = node.sender(k.teleop_feedback, "feedback", block=block, express=True)
        self.hand = node.sender(k.sim_hand, "hand", block=block, express=True)
        self.events = node.sender(k.events("teacher"), "event", block=True)
        self._states: queue.Queue = queue.Queue()
        self.answerer = Answerer(lockstep=block)  # which states to answer, and with what (services.lockstep)
        node.subscribe(k.state, "state", lambda _k, m: self._states.put(m))
        self.roster = Roster(node)
        self._warned_unseen = False

    def answer(self, state: dict) -> None:
        """Answer ``state`` as :class:`services.lockstep.Answerer` says: the person's step, sent in order, or the
        answer already given to it sent again."""
        cue = self.answerer.state(state)
        if cue.act is Act.REPEAT:
            self.hand.send(cue.hand)
            self.feedback.send(cue.feedback)
            return
        action = self.teacher.step(state)
        if action.note:
            log.info("%s %s", action.note, action.note_detail or "")
            self.events.send({"t": float(state["t"]), "source": "teacher", "name": action.note,
                              "detail": action.note_detail})
        h = action.hand
        reply = self.answerer.reply(
            state, event=action.event, translation=action.feedback, rotation=action.rotation,
            hand={"active": h.active, "target": list(h.target), "stiffness": h.stiffness, "damping": h.damping,
                  "action": h.action}, next_buttons_seq=self.buttons.seq)
        if reply.buttons is not None:
            self.buttons.send(reply.buttons)
        self.hand.send(reply.hand)
        self.feedback.send(reply.feedback)

    def barrier(self, timeout_s: float = 30.0) -> None:
        """Return once a logger, if one listens, has recorded everything this teacher sent.

        The session's last events (``round_finished``, ``session_finished``) are sent just before the teacher
        exits; on a loaded machine a fixed linger lost them. A request travels behind this session's earlier
        messages, and the logger answers ``flush`` only after recording all it received before it.
        """
        try:
            self.node.request(self.node.keys.logger_ctl("flush"), timeout=timeout_s)
        except ConnectionError:  # no logger in this session, or it is gone: nothing to wait for
            pass

    def run(self, stop: threading.Event, timeout_s: float) -> int:
        """Teach until the teacher is finished; 3 after ``timeout_s`` of wall time without progress.

        Realtime: the whole session's wall time. Lockstep: the wall time since the last state, since a lockstep
        session is bounded in robot time (the plant's ``--max-time``, the teacher's rounds) and a busy machine
        only makes it slower, not stuck; what the limit catches there is a session that no longer advances."""
        since = time.monotonic()
        while not stop.is_set() and not self.teacher.finished:
            if time.monotonic() - since > timeout_s:
                log.error("session not finished within %.0f s of wall time%s", timeout_s,
                          " without a new state" if self.clock == "lockstep" else "")
                return 3
            try:
                waiting = [self._states.get(timeout=0.1)]
            except queue.Empty:
                continue
            if self.clock == "lockstep":
                since = time.monotonic()
            while not self._states.empty():
                waiting.append(self._states.get_nowait())
            for state in self.answerer.pick(waiting):
                if self.teacher.finished or stop.is_set():
                    break
                if self.clock == "lockstep":  # what this answer sends must reach every participant the plant counts
                    unseen = self.roster.wait_for(state, PARTICIPANT_WAIT_S)
                    if unseen and not self._warned_unseen:
                        self._warned_unseen = True
                        log.warning("lockstep: answering state %d without having seen %s within %.0f s",
                                    state["seq"], ", ".join(sorted(unseen)), PARTICIPANT_WAIT_S)
                self.answer(state)
        return 0 if self.teacher.success else 1


def known_tasks() -> tuple[str, ...]:
    """The tasks with a scripted teacher (the experiments registry's)."""
    return tuple(teachers())


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The scripted teacher's own options (the session options are the template's)."""
    g = parser.add_argument_group("scripted teacher (ilosa teleop --teacher / --task TASK)")
    g.add_argument("--teacher", action="store_true",
                   help="use the scripted teacher (implied by --task; the default task is unplug)")
    g.add_argument("--task", default="unplug", choices=known_tasks(), metavar="TASK",
                   help=f"task to teach: {', '.join(known_tasks())} (default: %(default)s)")
    g.add_argument("--teacher-config", default=None, metavar="FILE",
                   help="JSON file of the teacher's config fields (default: the task's own)")
    g.add_argument("--clock", default="realtime", choices=("realtime", "lockstep"),
                   help="realtime: answer the newest state; lockstep: answer every state, holding a "
                        "lockstep/teacher token (default: %(default)s)")
    g.add_argument("--timeout", type=float, default=600.0, metavar="S",
                   help="give up after this much wall time [s]; with --clock lockstep, wall time without a new state "
                        "(default: %(default)s)")
    g.add_argument("--wait-plant", type=float, default=30.0, metavar="S",
                   help="wait this long for a plant to answer sim/ctl/info [s] (default: %(default)s)")
    g.add_argument("--max-rounds", type=int, default=None, metavar="N",
                   help="override the teacher's limit of correction rounds (default: the task's own)")


def _wait_for_scene(node: Node, stop: threading.Event, wait_s: float) -> dict:
    """The plant's scene info; IlosaError after ``wait_s`` seconds without an answer."""
    key = node.keys.sim_ctl("info")
    deadline = time.monotonic() + wait_s
    while not stop.is_set() and time.monotonic() < deadline:
        try:
            return node.request(key, timeout=1.0)["info"]
        except (ConnectionError, KeyError):
            stop.wait(0.1)
    where = ", ".join(node.opts.connect) or "no --connect endpoint"
    raise IlosaError(f"no plant answered {key} within {wait_s:.0f} s ({where}): the scripted teacher needs "
                     "a plant's scene; start one with 'ilosa plant' or point --connect at it")


def prepare(args: argparse.Namespace, stop: threading.Event) -> Plan:
    overrides = load_json_config(args.teacher_config) if args.teacher_config else {}
    if args.max_rounds is not None:
        if args.max_rounds < 1:
            raise ConfigError(f"--max-rounds={args.max_rounds} must be >= 1")
        overrides["max_rounds"] = args.max_rounds
    if not args.timeout > 0 or not args.wait_plant > 0:
        raise ConfigError(f"--timeout={args.timeout} and --wait-plant={args.wait_plant} must be > 0 s")

    def build(node: Node) -> Any:
        teacher = make_teacher(args.task, _wait_for_scene(node, stop, args.wait_plant), overrides)
        service = TeacherService(node, teacher, args.clock)
        return _Run(service, args.timeout)

    return Plan(build, lockstep_role="teacher" if args.clock == "lockstep" else None,
                banner=f"teacher up: task {args.task}, {args.clock} clock", linger_s=0.2)


@dataclass
class _Run:
    service: TeacherService
    timeout_s: float

    def run(self, stop: threading.Event) -> int:
        code = self.service.run(stop, self.timeout_s)
        self.service.barrier()
        return code


def main(argv: list[str] | None = None) -> int:
    return service_main(argv, name="teacher", prog="ilosa teleop", doc=__doc__,
                        add_arguments=add_arguments, prepare=prepare)


if __name__ == "__main__":
    raise SystemExit(main())
