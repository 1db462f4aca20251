"""Exact equality of two metric documents, NaN equal to NaN: the repeatability oracle of the experiments.

Two runs with the same seed must give the same numbers bit for bit; ``==`` on dicts fails on any NaN
(NaN != NaN), so :func:`differences` walks both documents and reports every leaf that differs, with
no key exempted.
"""

from __future__ import annotations

import math
from typing import Any, Iterator

import numpy as np


def differences(a: Any, b: Any, where: str = "") -> Iterator[str]:
    """``where: a != b`` for every leaf that differs (types, keys, lengths, values; NaN equals NaN)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                yield f"{where}/{k}: only in {'b' if k not in a else 'a'}"
            else:
                yield from differences(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple, np.ndarray)) and isinstance(b, (list, tuple, np.ndarray)):
        if len(a) != len(b):
            yield f"{where}: length {len(a)} != {len(b)}"
            return
        for i, (x, y) in enumerate(zip(a, b)):
            yield from differences(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return
    elif type(a) is not type(b) or a != b:
        yield f"{where}: {a!r} != {b!r}"


def assert_same(a: Any, b: Any) -> None:
    diff = list(differences(a, b))
    assert not diff, "\n".join(diff[:20])
