"""Compare two trees of ``metrics.json`` files number by number: a refactor or a speed-up must not move them.

``python -m services.experiments.compare_metrics BEFORE AFTER [--tol 1e-9]`` finds every ``metrics.json`` below
``BEFORE`` (an ``ilosa experiment all --runs 1 --seed 0 --out BEFORE`` tree, or an ``ilosa demo --out`` folder),
loads its twin at the same relative path below ``AFTER`` and walks both JSON documents together. Numbers must
agree to ``tol`` (absolute, or relative to the larger magnitude where that is above 1), every other value
exactly, and both must have the same keys. What differs between any two runs of the same code is skipped:
wall-clock figures (keys ``wall_s``, ``wall_time_s`` or ending in ``_wall_s``), file paths (``model``, ``path``,
``folder``, ``recording``), the demo's process ids (``services``), and two figures of the logger's own
recording that depend on when it was stopped after the session ended (``messages``, the number of messages
recorded, and ``session_time_s``, the robot time of the last state recorded). Prints one line per difference and a summary; exit 0 when nothing differs, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Iterator

SKIPPED = {"wall_s", "wall_time_s", "model", "path", "folder", "recording", "services", "messages",
           "session_time_s"}


def skipped(key: str) -> bool:
    return key in SKIPPED or key.endswith("_wall_s")


def differences(a: Any, b: Any, tol: float, where: str = "") -> Iterator[str]:
    """Yield ``where: before != after`` for every leaf that differs."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if skipped(str(k)):
                continue
            if k not in a or k not in b:
                yield f"{where}/{k}: only in {'after' if k not in a else 'before'}"
                continue
            yield from differences(a[k], b[k], tol, f"{where}/{k}")
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            yield f"{where}: length {len(a)} != {len(b)}"
            return
        for i, (x, y) in enumerate(zip(a, b)):
            yield from differences(x, y, tol, f"{where}[{i}]")
    elif isinstance(a, (int, float)) and isinstance(b, (int, float)) \
            and not isinstance(a, bool) and not isinstance(b, bool):
        if math.isnan(a) and math.isnan(b):
            return
        if not abs(a - b) <= tol * max(1.0, abs(a), abs(b)):
            yield f"{where}: {a!r} != {b!r} (|Δ| = {abs(a - b):.3g})"
    elif a != b:
        yield f"{where}: {a!r} != {b!r}"


def compare_trees(before: Path, after: Path, tol: float) -> tuple[int, list[str]]:
    """(number of files compared, difference lines) for every metrics.json below ``before``."""
    files = sorted(p.relative_to(before) for p in before.rglob("metrics.json"))
    lines: list[str] = []
    for rel in files:
        if not (after / rel).exists():
            lines.append(f"{rel}: missing in {after}")
            continue
        a = json.loads((before / rel).read_text())
        b = json.loads((after / rel).read_text())
        lines.extend(f"{rel}{d}" for d in differences(a, b, tol))
    return len(files), lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m services.experiments.compare_metrics",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("before", type=Path, help="folder of the run before the change")
    ap.add_argument("after", type=Path, help="folder of the run after the change")
    ap.add_argument("--tol", type=float, default=1e-9, help="tolerance on numbers (default: 1e-9)")
    args = ap.parse_args(argv)
    for d in (args.before, args.after):
        if not d.is_dir():
            print(f"compare_metrics: {d} is not a folder", file=sys.stderr)
            return 2
    n, lines = compare_trees(args.before, args.after, args.tol)
    if n == 0:
        print(f"compare_metrics: no metrics.json below {args.before}", file=sys.stderr)
        return 2
    for line in lines:
        print(line)
    print(f"{n} metrics files compared, {len(lines)} differences (tol {args.tol:g})")
    return 1 if lines else 0


if __name__ == "__main__":
    sys.exit(main())
