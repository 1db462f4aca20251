"""Small helpers for experiment tables: max/mean/min and the paper-beside-ours markdown layout."""

from __future__ import annotations

import math
from typing import Any, Sequence


def stats(values: Sequence[float]) -> dict[str, float]:
    """max, mean, min of the finite values (nan when there are none), and how many there were."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return {"max": math.nan, "mean": math.nan, "min": math.nan, "n": 0}
    return {"max": max(v), "mean": sum(v) / len(v), "min": min(v), "n": len(v)}


def fmt(key: str, value: Any) -> str:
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


def paper_table(paper: dict[str, tuple[float, float, float]], ours: dict[str, dict], labels: dict[str, str]) -> str:
    """Our max/mean/min beside the paper's, one row per metric."""
    lines = ["| metric | ours max | ours mean | ours min | paper max | paper mean | paper min |",
             "|---|---|---|---|---|---|---|"]
    for key, (pmax, pmean, pmin) in paper.items():
        o = ours.get(key, {})
        lines.append(f"| {labels.get(key, key)} | {fmt(key, o.get('max'))} | {fmt(key, o.get('mean'))} | "
                     f"{fmt(key, o.get('min'))} | {fmt(key, pmax)} | {fmt(key, pmean)} | {fmt(key, pmin)} |")
    return "\n".join(lines)
