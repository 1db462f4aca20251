"""The scripted teacher as a process: plays a person through the same keys a SpaceNavigator uses.

It answers every robot ``state`` with a ``feedback`` message (zero when the
person gives none), a ``buttons`` message when a button is pressed, and in
simulation a ``hand`` message (the virtual hand of the kinesthetic
demonstration, and the scene reset between rounds). Under the lockstep clock it
holds a ``lockstep/teacher`` token, so the plant and the policy wait for its
answer to each state. It exits with status 0 when the session is finished
(``session_finished`` event), 1 when the task was not learned within the rounds.
"""

from __future__ import annotations

import argparse
import logging
import queue
import threading
import time


from ilosa.errors import IlosaError

from .experiments.registry import make_teacher, teachers
from .config_files import load_json_config

from .session import Node, add_session_arguments, session_options_from_args, setup_logging, stop_on_signals

log = logging.getLogger("ilosa.teacher")



class TeacherService:
    """Wraps one scripted teacher; ``step`` runs on the thread calling :meth:`run`."""

    def __init__(self, node: Node, teacher, clock: str) -> None:
        self.node, self.teacher, self.clock = node, teacher, clock
        k = node.keys
        block = clock == "lockstep"
        self.buttons = node.sender(k.teleop_buttons, "buttons", block=True)
        self.feedback = node.sender(k.teleop_feedback, "feedback", block=block)
        self.hand = node.sender(k.sim_hand, "hand", block=block)
        self.events = node.sender(k.events("teacher"), "event", block=True)
        self._states: queue.Queue = queue.Queue()
        self.last_buttons_seq = -1
        node.subscribe(k.state, "state", lambda _k, m: self._states.put(m))

    def answer(self, state: dict) -> None:
        action = self.teacher.step(state)
        k = int(state["seq"]) if self.clock == "lockstep" else -1
        t = float(state["t"])
        if action.note:
            log.info("%s %s", action.note, action.note_detail or "")
            self.events.send({"t": t, "source": "teacher", "name": action.note, "detail": action.note_detail})
        if action.event != "none":
            self.last_buttons_seq = self.buttons.send(
                {"t": t, "state_seq": k, "buttons": 0, "event": action.event, "source": "scripted"})
        h = action.hand
        self.hand.send({"t": t, "state_seq": k, "active": h.active, "target": list(h.target),
                        "stiffness": h.stiffness, "damping": h.damping, "action": h.action})
        self.feedback.send({"t": t, "state_seq": k, "translation": list(action.feedback),
                            "rotation": [0.0, 0.0, 0.0], "source": "scripted", "buttons_seq": self.last_buttons_seq})

    def run(self, stop: threading.Event, timeout_s: float) -> int:
        started = time.monotonic()
        while not stop.is_set() and not self.teacher.finished:
            if time.monotonic() - started > timeout_s:
                log.error("session not finished within %.0f s of wall time", timeout_s)
                return 3
            try:
                state = self._states.get(timeout=0.1)
            except queue.Empty:
                continue
            if self.clock == "realtime":  # act on the newest state only
                while not self._states.empty():
                    state = self._states.get_nowait()
            self.answer(state)
        return 0 if self.teacher.success else 1


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_session_arguments(parser)
    g = parser.add_argument_group("scripted teacher")
    g.add_argument("--task", default="unplug", help=f"task to teach: {', '.join(teachers())} (default %(default)s)")
    g.add_argument("--teacher-config", default=None, metavar="FILE", help="JSON file of the teacher's config fields")
    g.add_argument("--clock", default="realtime", choices=("realtime", "lockstep"))
    g.add_argument("--timeout", type=float, default=600.0, help="give up after this much wall time [s]")
    g.add_argument("--max-rounds", type=int, default=None, help="override the teacher's round limit")
    g.add_argument("--log-level", default="INFO")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ilosa teleop --teacher", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        opts = session_options_from_args(args)
        overrides = load_json_config(args.teacher_config) if args.teacher_config else {}
        if args.max_rounds is not None:
            overrides["max_rounds"] = args.max_rounds
    except IlosaError as exc:
        log.error("%s", exc)
        return 2
    with Node("teacher", opts, log) as node:
        info = None
        deadline = time.monotonic() + 30.0
        while info is None and not stop.is_set() and time.monotonic() < deadline:
            try:
                info = node.request(node.keys.sim_ctl("info"), timeout=1.0)["info"]
            except (ConnectionError, KeyError):
                time.sleep(0.1)
        if info is None:
            log.error("no plant answered %s: the teacher needs to see the scene", node.keys.sim_ctl("info"))
            return 2
        try:
            teacher = make_teacher(args.task, info, overrides)
        except IlosaError as exc:
            log.error("%s", exc)
            return 2
        service = TeacherService(node, teacher, args.clock)
        if args.clock == "lockstep":
            node.declare_token(node.keys.lockstep("teacher"))
        log.info("teacher up: task %s, %s clock", args.task, args.clock)
        code = service.run(stop, args.timeout)
        time.sleep(0.2)  # let the last events leave before the session closes
        return code


if __name__ == "__main__":
    raise SystemExit(main())
