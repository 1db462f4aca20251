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

# The public names load on first use (PEP 562), so a process that needs only a light module of the package
# (the Foxglove logger's kinematics, a teacher's scene geometry) does not pay for MuJoCo and the compiled law.
from ilosa.lazy import lazy_names  # noqa: E402

_PUBLIC = {
    "MODES": ".command", "Command": ".command", "SimConfig": ".config", "ModelError": ".errors",
    "SceneError": ".errors", "SimulationError": ".errors", "SCENES": ".scenes", "PandaSim": ".sim",
    "SimPlant": ".plant", "PlantState": ".state",
}

__all__ = ["PandaSim", "SimPlant", "SimConfig", "PlantState", "SCENES", "MODES", "Command",
           "ModelError", "SceneError", "SimulationError"]


__getattr__, __dir__ = lazy_names(__name__, _PUBLIC, globals())
