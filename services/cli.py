"""The ``ilosa`` command: one entry point, a subcommand per program.

``demo``        the whole teaching session headless (the main job)
``up``          start a chosen set of services and supervise them
``policy``      the policy server
``plant``       the plant (``--backend sim`` or ``ros2``)
``teleop``      a SpaceNavigator (``--device``) or the scripted teacher
``logger``      MCAP recorder and metrics
``viz``         the session live in Foxglove (WebSocket server, services, teleop)
``router``      a Zenoh router for multi-host deployments
``keys``        ``keys init``: a CA, per-service certificates and Zenoh configs with ACLs
``ctl``         one control verb to the policy server (record, train, execute, ...)
``train``       train a model offline from saved demonstrations
``report``      the report and figures of a recorded session

Each command is one :func:`command` line below (name, module, one line of help); a new
program adds its line and nothing else. ``ilosa --help`` prints the list, ``ilosa <command>
--help`` the command's options.
"""

from __future__ import annotations

import importlib
import signal
import sys
from dataclasses import dataclass
from typing import Callable

from . import INTERRUPTS, hold_interrupts

if __name__ == "__main__" and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    hold_interrupts()  # ``python -m services.cli``: a Ctrl-C from here on is answered by main (services/__init__)


@dataclass(frozen=True)
class Command:
    """One subcommand: ``module.entry(argv) -> exit code``."""

    name: str
    module: str
    summary: str
    entry: str = "main"

    def load(self) -> Callable[[list[str]], int]:
        return getattr(importlib.import_module(self.module), self.entry)


#: every command, in the order ``ilosa --help`` lists them
COMMANDS: dict[str, Command] = {}


def command(name: str, module: str, summary: str, entry: str = "main") -> None:
    """Register a subcommand (one line per program)."""
    COMMANDS[name] = Command(name, module, summary, entry)


command("demo", "services.experiments.demo", "the whole teaching session headless, as separate processes (the main job)")
command("experiment", "services.experiments.cli", "the paper's experiments in simulation ('list' shows them)")
command("up", "services.up", "start a chosen set of services and supervise them")
command("policy", "services.policy.server", "the policy server (learning and execution)")
command("plant", "services.plant.sim", "the plant: --backend sim (MuJoCo Panda), franka (FCI) or ros2 (a real arm)")
command("teleop", "services.teleop_cli", "the teacher's input: a SpaceNavigator (--device) or the scripted teacher (--task)")
command("logger", "services.foxglove.logger", "MCAP recorder and session metrics")
command("viz", "services.foxglove.live", "the 3D scene live in Foxglove (a WebSocket server)")
command("router", "services.router", "a Zenoh router for deployments across machines")
command("keys", "services.identity", "'keys init': a CA, per-service certificates and Zenoh configs with ACLs")
command("ctl", "services.ctl", "one control verb to the policy server (record, train, execute, ...)")
command("train", "services.train", "train a model offline from saved demonstrations")
command("report", "services.experiments.report", "the report and figures of a recorded session (ilosa demo's, from an MCAP)")


def version() -> str:
    try:
        from importlib.metadata import PackageNotFoundError, version as _version
        return _version("ilosa")
    except PackageNotFoundError:
        return "unknown (not installed)"


def usage() -> str:
    width = max(len(n) for n in COMMANDS)
    lines = ["usage: ilosa <command> [options]", "", "commands:"]
    lines += [f"  {c.name:<{width}}  {c.summary}" for c in COMMANDS.values()]
    lines += ["", "Run 'ilosa <command> --help' for a command's options; 'ilosa --version' for the version."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    # Ctrl-C until the command's modules are in (MuJoCo, Zenoh: native code that turns an interrupt into an
    # ImportError, and Python's own imports, which raise KeyboardInterrupt anywhere) is held back and answered
    # then: one line, exit 130; the command itself answers a Ctrl-C from then on, and one that comes before it
    # can (while the command parses its arguments, say: argparse imports as it goes) is answered here the same way
    previous = hold_interrupts()
    cmd = ""
    try:
        argv = list(sys.argv[1:] if argv is None else argv)
        if not argv or argv[0] in ("-h", "--help", "help"):
            print(usage(), file=sys.stdout if argv else sys.stderr)
            return 0 if argv else 2
        if argv[0] in ("-V", "--version"):
            print(f"ilosa {version()}")
            return 0
        cmd, rest = argv[0], argv[1:]
        entry = COMMANDS.get(cmd)
        if entry is None:
            print(f"ilosa: unknown command {cmd!r}; commands: {', '.join(COMMANDS)} (ilosa --help)", file=sys.stderr)
            return 2
        run = entry.load()
    finally:
        if previous != signal.SIG_IGN:
            signal.signal(signal.SIGINT, previous)
    if INTERRUPTS:
        INTERRUPTS.clear()
        print(f"ilosa {cmd}: interrupted" if cmd else "ilosa: interrupted", file=sys.stderr)
        return 130
    try:
        return run(rest)
    except KeyboardInterrupt:  # before the command answers a Ctrl-C itself: while it parses its arguments, say
        print(f"ilosa {cmd}: interrupted", file=sys.stderr)
        return 130

if __name__ == "__main__":
    raise SystemExit(main())
