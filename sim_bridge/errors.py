"""Exceptions raised by the simulated plant.

All derive from the project's root :class:`ilosa.errors.IlosaError`, so one
``except IlosaError`` catches everything the project raises on purpose.
"""

from __future__ import annotations

from ilosa.errors import ConfigError, IlosaError


class ModelError(ConfigError):
    """A robot model (MJCF) is unusable: unreadable, or missing a named site or joint."""


class SceneError(ConfigError):
    """An unknown scene name, or a scene that cannot be built for this robot."""


class SimulationError(IlosaError):
    """The physics diverged (non-finite state) and the plant must be reset."""
