"""``ilosa ctl <verb> [PATH]``: send one control verb to the policy server and print its reply.

Verbs (``policy/ctl/<verb>``, see the README's contract): ``record``, ``train``, ``execute``,
``stop``, ``goal`` (mark the current position as the goal), ``discard`` (drop the last
demonstration before training), ``save [PATH]``, ``load [PATH]`` (without PATH: the server's
``--model``), ``status``, ``reset``.

The reply is printed as one line of JSON on stdout. Exit status: 0 for an ``ok`` reply, 1 for an
error reply (printed the same way) or when no policy server answers (one line on stderr), 2 for a
bad command line (one line on stderr). Example, against ``ilosa up`` on this machine::

    ilosa ctl record --connect tcp/127.0.0.1:<port printed by ilosa up>
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading

from ilosa.errors import IlosaError

from .keys import POLICY_VERBS
from .session import Node, add_session_arguments, session_options_from_args

log = logging.getLogger("ilosa.ctl")

#: verbs that take a file path
PATH_VERBS = ("save", "load")


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line is one line on stderr and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"ilosa ctl: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="ilosa ctl", description=__doc__.split("\n\n")[0])
    parser.add_argument("verb", help=f"one of: {', '.join(POLICY_VERBS)}")
    parser.add_argument("path", nargs="?", default=None, help="model file for save and load")
    parser.add_argument("--wait", type=float, default=5.0,
                        help="how long to look for the policy server [s] (default %(default)s)")
    parser.add_argument("--timeout", type=float, default=600.0,
                        help="how long to wait for the reply [s]; training takes a while (default %(default)s)")
    add_session_arguments(parser)
    return parser


def _fail(message: str, code: int) -> int:
    print(f"ilosa ctl: {message}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.verb not in POLICY_VERBS:
        return _fail(f"verb {args.verb!r} unknown; valid: {', '.join(POLICY_VERBS)}", 2)
    if args.path is not None and args.verb not in PATH_VERBS:
        return _fail(f"verb {args.verb!r} takes no path (only {', '.join(PATH_VERBS)} do)", 2)
    if not (args.wait > 0 and args.timeout > 0):
        return _fail(f"--wait={args.wait} and --timeout={args.timeout} must be > 0", 2)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        opts = session_options_from_args(args)
        with Node("ctl", opts, log) as node:
            seen = threading.Event()
            node.watch_liveliness(node.keys.alive("policy"), lambda _k, alive: alive and seen.set())
            if not seen.wait(args.wait):
                where = ", ".join(opts.connect) or "no --connect endpoint given"
                return _fail(f"no policy server found within {args.wait:g} s ({where})", 1)
            payload = {"path": args.path} if args.path is not None else {}
            reply = node.request(node.keys.policy_ctl(args.verb), payload, timeout=args.timeout)
    except IlosaError as exc:
        return _fail(str(exc), 2)
    except ConnectionError as exc:
        return _fail(str(exc), 1)
    print(json.dumps(reply, sort_keys=True))
    return 0 if reply.get("ok") else 1


if __name__ == "__main__":
    raise SystemExit(main())
