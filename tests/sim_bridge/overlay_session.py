"""The viewer's overlay on a screen (run by test_viewer_overlay.py under Xvfb, with MUJOCO_GL=glfw).

``python -m tests.sim_bridge.overlay_session OUT_DIR`` opens :class:`sim_bridge.viewer.PlantViewer` on the free
scene, draws an attractor, one stiffness arrow at k_max along +y and a demonstration, syncs the window
until a screenshot shows it, writes ``OUT_DIR/overlay.png`` (the whole X screen) and prints one JSON line:
the TCP, the attractor, the arrow's tip, the demonstration, the window's geometry and the camera.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from sim_bridge import PandaSim
from sim_bridge.viewer import ARROW_M, Overlay, PlantViewer

from .xscreen import screenshot, viewer_window

K_MAX = 2000.0


def main(out: str) -> int:
    sim = PandaSim("free", seed=0)
    viewer = PlantViewer(sim, rate_hz=30.0, clock=time.monotonic)
    tcp = sim.state().tcp_pos
    attractor = tcp + np.array([0.0, -0.12, -0.06])
    demo = [tcp + np.array([0.0, -0.2 + 0.01 * i, -0.12]) for i in range(21)]
    overlay = Overlay(attractor=attractor, stiffness=np.array([0.0, K_MAX, 0.0]), variance=0.0, k_max=K_MAX,
                      demos=[demo], text=[("policy", "executing"), ("plant", "impedance")])
    display = os.environ["DISPLAY"]
    win = viewer_window(display)
    deadline = time.monotonic() + 120.0
    img = None
    while time.monotonic() < deadline:  # llvmpipe takes a while for the first frames
        viewer.update(overlay)
        time.sleep(0.1)
        if viewer.syncs > 10:
            img = screenshot(display)
            if img.std() > 10:
                break
    time.sleep(0.5)
    viewer.update(overlay)
    time.sleep(0.5)
    from PIL import Image

    Image.fromarray(screenshot(display)).save(os.path.join(out, "overlay.png"))
    cam = viewer.handle.cam
    print(json.dumps({
        "tcp": tcp.tolist(), "attractor": attractor.tolist(), "tip": (tcp + [0.0, ARROW_M, 0.0]).tolist(),
        "demo": np.asarray(demo).tolist(), "window": list(win[1:]),
        "camera": [list(cam.lookat), float(cam.distance), float(cam.azimuth), float(cam.elevation)],
        "blank": img is None or float(img.std()) <= 10,
    }))
    sys.stdout.flush()
    viewer.release()
    os._exit(0)  # as viewer_session: no GLFW teardown on Xvfb


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))
