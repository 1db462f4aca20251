"""The ``ilosa`` command: one entry point, a subcommand per program.

==============  ===========================================================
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
==============  ===========================================================
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "demo": "services.demo",
    "up": "services.up",
    "policy": "services.policy_server",
    "plant": "services.plant_service",
    "logger": "services.logger",
    "viz": "services.viz",
    "router": "services.router",
    "keys": "services.identity",
    "experiment": "services.experiments.cli",
    "ctl": "services.ctl",
    "train": "services.train",
}


def _teleop(argv: list[str]) -> int:
    if any(a == "--device" or a.startswith("--device=") for a in argv):
        return importlib.import_module("services.device_teleop").main(argv)
    argv = [a for a in argv if a != "--teacher"]
    return importlib.import_module("services.teacher_service").main(argv)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        print("\nRun 'ilosa <command> --help' for a command's options.")
        return 0 if argv else 2
    cmd, rest = argv[0], argv[1:]
    if cmd == "teleop":
        return _teleop(rest)
    module = COMMANDS.get(cmd)
    if module is None:
        print(f"ilosa: unknown command {cmd!r}; commands: {', '.join(sorted([*COMMANDS, 'teleop']))}",
              file=sys.stderr)
        return 2
    return importlib.import_module(module).main(rest)


if __name__ == "__main__":
    raise SystemExit(main())
