"""sim_bridge: a MuJoCo Franka Panda under Cartesian impedance control, with the ILoSA task scenes.

>>> from sim_bridge import PandaSim
>>> sim = PandaSim("unplug")
>>> sim.command(sim.state().tcp_pos + [0, 0, 0.05], [600, 600, 600])
True
>>> sim.step(100)

Headless machines: when neither ``MUJOCO_GL`` nor a display is set, ``MUJOCO_GL=egl``
is chosen before MuJoCo is imported, so offscreen rendering works.
"""

from __future__ import annotations

import os as _os
import sys as _sys

if ("MUJOCO_GL" not in _os.environ and _sys.platform.startswith("linux")
        and not _os.environ.get("DISPLAY") and not _os.environ.get("WAYLAND_DISPLAY")
        and "mujoco" not in _sys.modules):
    _os.environ["MUJOCO_GL"] = "egl"

from .command import MODES, Command  # noqa: E402
from .config import SimConfig  # noqa: E402
from .errors import ModelError, SceneError, SimulationError  # noqa: E402
from .scenes import SCENES  # noqa: E402
from .sim import PandaSim  # noqa: E402
from .plant import SimPlant  # noqa: E402
from .state import PlantState  # noqa: E402

__all__ = ["PandaSim", "SimPlant", "SimConfig", "PlantState", "SCENES", "MODES", "Command",
           "ModelError", "SceneError", "SimulationError"]
