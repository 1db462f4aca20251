"""A package's public names loaded on first use (PEP 562), so that importing one light module of a package
does not import every module its ``__init__`` names.

In a package's ``__init__``::

    __getattr__, __dir__ = lazy_names(__name__, {"Policy": ".policy"}, globals())
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Mapping


def lazy_names(package: str, names: Mapping[str, str], namespace: dict[str, Any]
               ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The module-level ``__getattr__`` and ``__dir__`` of ``package``: ``names`` maps each public name to the
    relative module that defines it; a name is imported once, on first access, and kept in ``namespace``."""

    def __getattr__(name: str) -> Any:
        if name not in names:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(names[name], package), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(names))

    return __getattr__, __dir__
