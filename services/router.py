"""``ilosa router``: a Zenoh router process for deployments across machines.

Services on other hosts run as clients (``--mode client --connect tcp/<router>:7447``).
"""

from __future__ import annotations

import argparse
import logging
import threading

from typing import Any

from .keys import DEFAULT_ROBOT
from .runtime import service_main
from .session import SessionOptions, check_session_options, open_session

log = logging.getLogger("ilosa.router")


DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh router")
    g.add_argument("--robot", default=DEFAULT_ROBOT, help=argparse.SUPPRESS)  # every command takes --robot
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default: {DEFAULT_LISTEN}; "
                        "use tcp/0.0.0.0:7447 across hosts)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to (repeatable; default: none)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="zenoh JSON5 config file read first; the options above override it (default: none)")


class _Router:
    def __init__(self, session: Any) -> None:
        self.session = session

    def run(self, stop: threading.Event) -> int:
        stop.wait()
        self.session.close()
        return 0


def prepare(args: argparse.Namespace, _stop: threading.Event) -> int:
    opts = SessionOptions(robot=args.robot, mode="router", listen=tuple(args.listen or [DEFAULT_LISTEN]),
                          connect=tuple(args.connect), config_file=args.zenoh_config)
    check_session_options(opts)
    session = open_session(opts)  # a router is a bare session: no liveliness token, no Node
    log.info("zenoh router listening on %s", ", ".join(opts.listen))
    return _Router(session).run(_stop)


def main(argv: list[str] | None = None) -> int:
    return service_main(argv, name="router", prog="ilosa router", doc=__doc__, add_arguments=add_arguments,
                        prepare=prepare, session=False)


if __name__ == "__main__":
    raise SystemExit(main())
