"""Reading configuration files (JSON) for the services; one place for the error messages."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ilosa.errors import ConfigError


def load_json_config(path: str | Path) -> dict[str, Any]:
    """Read a JSON object from ``path``; ConfigError naming the file on any problem."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc}") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"config file {path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a JSON object, not {type(data).__name__}")
    return data
