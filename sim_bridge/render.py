"""Pictures of the plant: offscreen PNGs (headless with ``MUJOCO_GL=egl``) and the passive viewer."""

from __future__ import annotations

import logging
import os
import time
from typing import Callable

import mujoco
import numpy as np

from ilosa.errors import IlosaError

log = logging.getLogger(__name__)


class RenderError(IlosaError):
    """No OpenGL context could be made (set MUJOCO_GL=egl before importing mujoco on a headless machine)."""


def render_png(model: mujoco.MjModel, data: mujoco.MjData, path: str, width: int = 640, height: int = 480,
               camera: str | int = -1) -> str:
    """Render the current state offscreen and write a PNG to ``path`` (or an open binary file); returns ``path``.

    camera: a camera name of the model ("front", "side" in the generated model) or -1 for the free camera.
    """
    import matplotlib.image

    try:
        renderer = mujoco.Renderer(model, height=int(height), width=int(width))
    except Exception as exc:  # GL back ends raise a variety of errors
        raise RenderError(
            f"cannot open an OpenGL context ({exc}); on a headless machine set MUJOCO_GL=egl before "
            "importing mujoco (sim_bridge does this when imported first)") from exc
    try:
        if camera == -1:
            cam = mujoco.MjvCamera()
            cam.lookat[:] = (0.4, 0.0, 0.25)
            cam.distance, cam.azimuth, cam.elevation = 1.6, 150.0, -25.0
            renderer.update_scene(data, camera=cam)
        else:
            renderer.update_scene(data, camera=camera)
        pixels = renderer.render()
    finally:
        renderer.close()
    if not hasattr(path, "write"):  # a path; else an open binary file, written as PNG from its position
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    matplotlib.image.imsave(path, np.ascontiguousarray(pixels), format="png")
    return path


def has_display() -> bool:
    """True when a window can be opened (X11 or Wayland display set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_viewer(model: mujoco.MjModel, data: mujoco.MjData, step: Callable[[int], None], timestep: float) -> None:
    """Run a plant in real time in MuJoCo's passive viewer until the window closes.

    ``step(n)`` advances the plant ``n`` physics steps of ``timestep`` [s] each (``PandaSim.step``, whose
    ``model`` and ``data`` are drawn); ten steps a frame, paced to the wall clock.
    """
    if not has_display():
        raise RenderError("no display: use PandaSim.render(path) for offscreen PNGs instead")
    import mujoco.viewer

    with mujoco.viewer.launch_passive(model, data) as viewer:
        while viewer.is_running():
            start = time.perf_counter()
            step(10)
            viewer.sync()
            time.sleep(max(0.0, 10 * timestep - (time.perf_counter() - start)))
