"""``ilosa router``: a Zenoh router process for deployments across machines.

Services on other hosts run as clients (``--mode client --connect tcp/<router>:7447``). Routers link
router to router with ``--connect`` (``deploy/fleet/router-b.json5``). The endpoints to listen on come
from ``--listen``, else from the ``--zenoh-config`` file, else ``tcp/127.0.0.1:7447``.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
from typing import Any

from ilosa.errors import ConfigError

from .keys import DEFAULT_ROBOT
from .runtime import service_main
from .session import SessionOptions, check_session_options, make_config, open_session

log = logging.getLogger("ilosa.router")


DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("zenoh router")
    g.add_argument("--robot", default=DEFAULT_ROBOT, help=argparse.SUPPRESS)  # every command takes --robot
    g.add_argument("--mode", default="router", choices=("router",), help=argparse.SUPPRESS)  # as the launcher says
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default: the --zenoh-config file's, else "
                        f"{DEFAULT_LISTEN}; use tcp/0.0.0.0:7447 across hosts)")
    g.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another router to connect to (repeatable; default: none)")
    g.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="zenoh JSON5 config file read first; the options above override it (default: none)")


def _endpoint_list(config: Any, key: str) -> list[str]:
    """The router's endpoints under ``key`` of a ``zenoh.Config``: Zenoh keeps a list, or a map of lists per
    mode (``{router: [...], peer: [...]}``, DEFAULT_CONFIG.json5)."""
    value = json.loads(config.get_json(key))
    if isinstance(value, dict):
        value = value.get("router", [])
    return [str(e) for e in value or []]


class _Router:
    def __init__(self, session: Any) -> None:
        self.session = session

    def run(self, stop: threading.Event) -> int:
        stop.wait()
        self.session.close()
        return 0


def prepare(args: argparse.Namespace, _stop: threading.Event) -> int:
    listen = args.listen or ([] if args.zenoh_config else [DEFAULT_LISTEN])  # the file's own, when it has one
    opts = SessionOptions(robot=args.robot, mode="router", listen=tuple(listen),
                          connect=tuple(args.connect), config_file=args.zenoh_config)
    check_session_options(opts)
    config = make_config(opts)
    listening = _endpoint_list(config, "listen/endpoints")
    if not listening:
        raise ConfigError(f"the router listens nowhere: give --listen (e.g. {DEFAULT_LISTEN}) or listen.endpoints "
                          f"in {args.zenoh_config}")
    session = open_session(opts)  # a router is a bare session: no liveliness token, no Node
    linked = _endpoint_list(config, "connect/endpoints")
    log.info("zenoh router listening on %s%s", ", ".join(listening), f"; linked to {', '.join(linked)}" if linked else "")
    return _Router(session).run(_stop)


def main(argv: list[str] | None = None) -> int:
    return service_main(argv, name="router", prog="ilosa router", doc=__doc__, add_arguments=add_arguments,
                        prepare=prepare, session=False)


if __name__ == "__main__":
    raise SystemExit(main())
