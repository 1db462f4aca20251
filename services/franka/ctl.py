"""``python -m services.franka.ctl resume|recover|info [--connect ...]``: the operator's verbs for the franka backend.

``resume`` releases the latched start hold (the next fresh policy command moves the arm); ``recover``
runs libfranka's ``automatic_error_recovery`` after a reflex (the arm then waits for ``resume`` again);
``info`` prints what the backend says of the robot. The reply is printed as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading

from ..runtime import setup_logging
from ..session import Node, add_session_arguments, session_options_from_args

log = logging.getLogger("ilosa.franka.ctl")
VERBS = ("resume", "recover", "info")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.franka.ctl", description=__doc__.split("\n")[0])
    parser.add_argument("verb", choices=VERBS)
    parser.add_argument("--timeout", type=float, default=10.0, help="wait this long for the reply [s]")
    add_session_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging("WARNING")
    with Node("operator", session_options_from_args(args), log) as node:
        key = node.keys.sim_ctl("info") if args.verb == "info" else node.keys.plant_ctl(args.verb)
        # a query sent before the session has reached the plant finds nobody: wait for its token first
        seen = threading.Event()
        node.watch_liveliness(node.keys.alive("plant"), lambda _k, alive: alive and seen.set())
        if not seen.wait(args.timeout):
            log.error("no plant on the mesh within %.0f s (its token %s)", args.timeout, node.keys.alive("plant"))
            return 1
        try:
            reply = node.request(key, timeout=args.timeout)
        except ConnectionError as exc:
            log.error("no franka backend answered %s: %s", key, exc)
            return 1
    print(json.dumps(reply))  # the command's product
    return 0 if reply.get("ok") else 1


if __name__ == "__main__":
    raise SystemExit(main())
