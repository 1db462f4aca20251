"""``ilosa teleop``: the teacher's input, from a SpaceNavigator or from the scripted teacher.

- ``ilosa teleop --device hidraw`` (or ``spacenavd``, see :mod:`services.device_teleop`): a person with
  a SpaceNavigator / SpaceMouse; ``--echo`` checks the device without Zenoh.
- ``ilosa teleop --teacher`` or ``--task TASK`` (see :mod:`services.teacher_service`): the scripted
  teacher, which plays a person for a plant in simulation.

A bare ``ilosa teleop`` names neither, so it stops at once with a one-line hint instead of guessing.
"""

from __future__ import annotations

import sys

from . import device_teleop, teacher_service
from .runtime import EXIT_USAGE, add_log_argument, make_parser
from .session import add_session_arguments

PROG = "ilosa teleop"
CHOOSE = (f"{PROG}: choose the input: --device hidraw|spacenavd (a SpaceNavigator) or --teacher / --task TASK "
          f"(the scripted teacher, tasks {', '.join(teacher_service.known_tasks())}); see {PROG} --help")


def _given(argv: list[str], *options: str) -> bool:
    return any(a == o or a.startswith(o + "=") for a in argv for o in options)


def help_text() -> str:
    """Both programs' options in one help page."""
    parser = make_parser(PROG, __doc__, add_help=False)
    device_teleop.add_arguments(parser)
    teacher_service.add_arguments(parser)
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
        return device_teleop.main(argv)
    if teacher:
        return teacher_service.main(argv)
    if _given(argv, "-h", "--help"):
        print(help_text())
        return 0
    print(CHOOSE, file=sys.stderr)
    return EXIT_USAGE


if __name__ == "__main__":
    raise SystemExit(main())
