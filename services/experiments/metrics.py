"""The metric helpers every experiment shares: push time, data efficiency, max/mean/min and the paper tables.

- :func:`push_time`: time spent pushing the SpaceNavigator [s] from the robot times of its non-zero
  messages (the paper's "feedback time"), and :func:`data_efficiency`: share of feedback inputs that
  modified existing data instead of appending a point (paper §IV), NaN when there was no input: the
  task-neutral live metrics' own (:mod:`services.session_metrics`), the one convention of every experiment;
- :func:`stats`, :func:`fmt`, :func:`paper_table`: the max/mean/min of a metric over runs and the markdown
  layout of our numbers beside the paper's.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Sequence

from ..session_metrics import DEVICE_PERIOD_S, PUSH_GAP_S, data_efficiency, push_time

__all__ = ["DEVICE_PERIOD_S", "PUSH_GAP_S", "data_efficiency", "push_time", "feedback_time", "rounded", "stats",
           "fmt", "paper_table", "GOAL_TOLERANCE_M", "spans", "demo_time"]


def feedback_time(times: Iterable[float], gap_s: float = PUSH_GAP_S) -> float:
    """The feedback time [s] of device messages at robot times ``times`` in any order (:func:`push_time`
    of the sorted times, the device period measured from the pushes themselves)."""
    return push_time(sorted(float(t) for t in times), gap_s)


def rounded(value: Any, digits: int = 6) -> Any:
    """``value`` with every float rounded to ``digits`` significant digits, for files people read.

    Robot times are whole ticks of 10 ms and positions matter to the micrometre, but sums of ticks carry
    binary noise (4.029999999999681 s); six significant digits keep every meaningful figure. NaN and
    infinities stay as they are; maps and lists are rounded inside.
    """
    if isinstance(value, float):
        return float(f"{value:.{digits}g}") if math.isfinite(value) else value
    if isinstance(value, dict):
        return {k: rounded(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [rounded(v, digits) for v in value]
    return value


def stats(values: Iterable[Any]) -> dict[str, float]:
    """max, mean, min of the finite values (NaN when there are none), and how many there were."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return {"max": math.nan, "mean": math.nan, "min": math.nan, "n": 0}
    return {"max": max(v), "mean": sum(v) / len(v), "min": min(v), "n": len(v)}


def fmt(key: str, value: Any) -> str:
    """A metric for a markdown table: efficiency in %, ``*_m`` to 0.1 mm, other floats to 2 places."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if "efficiency" in key:
        return f"{100 * value:.2f}"
    if key.endswith("_m"):
        return f"{value:.4f}"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def paper_table(paper: dict[str, Sequence[float]], ours: dict[str, dict], labels: dict[str, str]) -> str:
    """Our max/mean/min beside the paper's (max, mean, min), one row per metric."""
    lines = ["| metric | ours max | ours mean | ours min | paper max | paper mean | paper min |",
             "|---|---|---|---|---|---|---|"]
    for key, (pmax, pmean, pmin) in paper.items():
        o = ours.get(key, {})
        lines.append(f"| {labels.get(key, key)} | {fmt(key, o.get('max'))} | {fmt(key, o.get('mean'))} | "
                     f"{fmt(key, o.get('min'))} | {fmt(key, pmax)} | {fmt(key, pmean)} | {fmt(key, pmin)} |")
    return "\n".join(lines)


#: the tasks' goal tolerance (paper §IV: 3 cm) [m]
GOAL_TOLERANCE_M = 0.03


def spans(rec: Any, start: str, stop: str, source: str | None = None) -> list[tuple[float, float]]:
    """(t_start, t_stop) robot-time pairs of ``start`` → ``stop`` events of ``rec`` (a recording's
    ``events``, ``(t, source, name, detail)``) from ``source`` (any when None), in order; a second start
    before a stop restarts the span."""
    out, t0 = [], None
    for t, src, name, _ in rec.events:
        if source is not None and src != source:
            continue
        if name == start:
            t0 = t
        elif name == stop and t0 is not None:
            out.append((t0, t))
            t0 = None
    return out


def demo_time(rec: Any) -> float:
    """Demonstration time [s]: robot time from each ``recording_started`` to its ``recording_stopped``
    (the policy's events), summed over the demonstrations."""
    from .contract import POLICY, PolicyEvent

    return float(sum(b - a for a, b in spans(rec, PolicyEvent.RECORDING_STARTED, PolicyEvent.RECORDING_STOPPED,
                                             POLICY)))
