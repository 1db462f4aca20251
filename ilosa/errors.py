"""The one root exception of the project and its direct subclasses.

Every package (``ilosa``, ``sim_bridge``, ``teleop``, ``services``) raises
subclasses of :class:`IlosaError`, so a caller can catch everything the
project raises with one ``except IlosaError``. Messages name the bad value
and say what would be valid.
"""

from __future__ import annotations


class IlosaError(Exception):
    """Root of every exception raised on purpose by this project."""


class ConfigError(IlosaError, ValueError):
    """A configuration value is out of range or of the wrong kind."""


class ModelFileError(IlosaError):
    """A saved model file is corrupt, truncated or of an unknown version."""


class NumericalError(IlosaError, ArithmeticError):
    """A numerical step failed (for example a Cholesky factorisation)."""


class SchemaError(IlosaError, ValueError):
    """A message on the wire does not match its schema."""


class InputError(IlosaError, ValueError):
    """An argument passed to the library (a position, a feedback vector) has the wrong shape or is not finite."""
