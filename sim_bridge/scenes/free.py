"""``free``: the empty table, nothing to touch; for step responses and disturbance tests."""

from __future__ import annotations

from .base import Scene


class FreeScene(Scene):
    """Empty table; the TCP starts at (0.45, 0, 0.30) m pointing down."""

    name = "free"
