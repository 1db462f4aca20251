"""``ilosa router``: a Zenoh router process for deployments across machines.

Services on other hosts run as clients (``--mode client --connect tcp/<router>:7447``).
"""

from __future__ import annotations

import argparse
import logging
import threading

from ilosa.errors import IlosaError

from .session import SessionOptions, open_session, setup_logging, stop_on_signals

log = logging.getLogger("ilosa.router")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ilosa router", description=__doc__.split("\n\n")[0])
    parser.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                        help="endpoint to listen on (default tcp/127.0.0.1:7447; use tcp/0.0.0.0:7447 across hosts)")
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--zenoh-config", default=None, metavar="FILE")
    parser.add_argument("--log-level", default="INFO")
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        opts = SessionOptions(mode="router", listen=tuple(args.listen or ["tcp/127.0.0.1:7447"]),
                              connect=tuple(args.connect), config_file=args.zenoh_config)
        session = open_session(opts)
    except IlosaError as exc:
        log.error("%s", exc)
        return 2
    stop = threading.Event()
    stop_on_signals(stop)
    log.info("zenoh router listening on %s", ", ".join(opts.listen))
    stop.wait()
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
