"""Task scenes of the paper (Section IV) for the simulated Panda."""

from __future__ import annotations

from ..config import SimConfig
from ..errors import SceneError
from .base import Scene
from .box import BoxScene
from .free import FreeScene
from .insert import InsertScene
from .pick import PickScene
from .unplug import UnplugScene
from .whiteboard import WhiteboardScene

_SCENES = {cls.name: cls for cls in (FreeScene, UnplugScene, BoxScene, WhiteboardScene, InsertScene,
                                         PickScene)}
SCENES: tuple[str, ...] = tuple(_SCENES)


def make_scene(name: str, config: SimConfig) -> Scene:
    """A fresh scene object by name; unknown names are refused with the valid ones listed."""
    if not isinstance(name, str) or name not in _SCENES:
        raise SceneError(f"unknown scene {name!r}; valid scenes: {list(SCENES)}")
    return _SCENES[name](config)


__all__ = ["SCENES", "Scene", "make_scene"]
