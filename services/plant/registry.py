"""The list of plant backends, and the command line that picks one (``ilosa plant --backend NAME``).

A backend is a module with ``add_arguments(parser)`` (its own options only; the session options,
``--backend`` and ``--log-level`` are added here) and ``run(args) -> int`` (the exit code). The
module is imported only when its backend is chosen, so ``--help`` of one backend does not import
another's dependencies, and ``ilosa plant --backend ros2 --help`` shows the ROS 2 options.
"""

from __future__ import annotations

import argparse
import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import Sequence

from ilosa.errors import ConfigError

from ..runtime import add_log_argument, make_parser, resolve_argv
from .. import exposure
from ..session import add_session_arguments


@dataclass(frozen=True)
class Backend:
    """name: the ``--backend`` value; module: the backend's module; summary: one line for ``--help``."""

    name: str
    module: str
    summary: str

    def load(self) -> ModuleType:
        return importlib.import_module(self.module)


#: every backend, in the order ``--help`` lists them; the first is the default
BACKENDS: dict[str, Backend] = {b.name: b for b in (
    Backend("sim", "services.plant.sim", "the simulated MuJoCo Panda"),
    Backend("ros2", "services.ros2_bridge.bridge", "a real arm through ROS 2 (see README)"),
    Backend("franka", "services.franka.backend", "a real Franka through libfranka / FCI (see README)"),
)}
DEFAULT = next(iter(BACKENDS))


def backend(name: str) -> Backend:
    """The backend called ``name``; ConfigError naming the valid ones otherwise."""
    if name not in BACKENDS:
        raise ConfigError(f"plant backend {name!r} unknown; valid: {', '.join(BACKENDS)}")
    return BACKENDS[name]


def _backend_arg(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--backend", default=DEFAULT, choices=tuple(BACKENDS),
                        help="; ".join(f"{b.name}: {b.summary}" for b in BACKENDS.values())
                        + "; 'ilosa plant --backend NAME --help' lists a backend's options (default: %(default)s)")


def parse_args(argv: Sequence[str] | None, prog: str = "ilosa plant",
               description: str = "") -> tuple[Backend, argparse.Namespace]:
    """Pick the backend from ``argv`` (None: ``sys.argv[1:]``), then parse with its own options."""
    argv = resolve_argv(argv)
    pre = make_parser(prog, None, add_help=False)
    _backend_arg(pre)
    known, _ = pre.parse_known_args(argv)
    chosen = BACKENDS[known.backend]
    parser = make_parser(f"{prog} --backend {chosen.name}", description)
    _backend_arg(parser)
    chosen.load().add_arguments(parser)
    if chosen.name != DEFAULT:  # a real arm: authenticated, or loopback only (services.exposure)
        exposure.add_arguments(parser)
    add_session_arguments(parser)
    add_log_argument(parser)
    return chosen, parser.parse_args(argv)
