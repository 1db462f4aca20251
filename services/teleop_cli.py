"""``ilosa teleop``: the teacher's input, from a SpaceNavigator or from the scripted teacher.

- ``ilosa teleop --device hidraw`` (or ``spacenavd``, see :mod:`services.device_teleop`): a person with
  a SpaceNavigator / SpaceMouse; ``--echo`` checks the device without Zenoh.
- ``ilosa teleop --teacher`` or ``--task TASK`` (see :mod:`services.experiments.teacher_service`): the scripted
  teacher, which plays a person for a plant in simulation.

A bare ``ilosa teleop`` names neither, so it stops at once with a one-line hint instead of guessing.
"""

from __future__ import annotations

import sys

import importlib

from .runtime import EXIT_USAGE, add_log_argument, make_parser
from .session import add_session_arguments

PROG = "ilosa teleop"
# imported when chosen: a device needs none of the experiments' teachers, and they take long to import
DEVICE, TEACHER = "services.device_teleop", "services.experiments.teacher_service"


def choose() -> str:
    tasks = importlib.import_module(TEACHER).known_tasks()
    return (f"{PROG}: choose the input: --device hidraw|spacenavd (a SpaceNavigator) or --teacher / --task TASK "
            f"(the scripted teacher, tasks {', '.join(tasks)}); see {PROG} --help")


def _given(argv: list[str], *options: str) -> bool:
    return any(a == o or a.startswith(o + "=") for a in argv for o in options)


def help_text() -> str:
    """Both programs' options in one help page."""
    parser = make_parser(PROG, __doc__, add_help=False)
    importlib.import_module(DEVICE).add_arguments(parser)
    importlib.import_module(TEACHER).add_arguments(parser)
    add_session_arguments(parser)
    add_log_argument(parser)
    return parser.format_help()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    device = _given(argv, "--device", "--echo")
    teacher = _given(argv, "--teacher", "--task", "--teacher-config", "--max-rounds")
    if device and teacher:
        print(f"{PROG}: --device and --teacher/--task exclude each other: one input per process", file=sys.stderr)
        return EXIT_USAGE
    if device:
        return importlib.import_module(DEVICE).main(argv)
    if teacher:
        return importlib.import_module(TEACHER).main(argv)
    if _given(argv, "-h", "--help"):
        print(help_text())
        return 0
    print(choose(), file=sys.stderr)
    return EXIT_USAGE


if __name__ == "__main__":
    raise SystemExit(main())
