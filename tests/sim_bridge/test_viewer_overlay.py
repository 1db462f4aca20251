"""The viewer's overlay is visible on the screen: the attractor sphere where it is, a stiffness arrow 15 cm long.

Issue #26 item 3: in 16 screenshots of the findings there was no sphere and the arrows were 2 cm tips. Under
Xvfb, ``overlay_session.py`` draws an attractor away from the arm, one arrow at maximum stiffness along +y
and a demonstration; the test projects those points with MuJoCo's own free camera at the window's camera
(the oracle of where they must be drawn) and reads the screenshot's pixels there: the sphere's colour (the
variance colour, green at variance 0) at its centre, the arrow's green along the projected 15 cm and not
beyond, and the demonstration's blue along its points.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from .xscreen import project, screen_or_skip, stop

ROOT = Path(__file__).resolve().parents[2]


def green(px: np.ndarray) -> bool:
    r, g, b = (int(v) for v in px)
    return g > 70 and g > r + 40 and g > b + 40  # the variance colour at 0, lit or in the shaft's shade


def blue(px: np.ndarray) -> bool:
    r, g, b = (int(v) for v in px)
    return b > 110 and b > r + 50


def near(img: np.ndarray, uv, test, radius: int = 2) -> bool:
    c, r = int(round(uv[0])), int(round(uv[1]))
    return any(test(img[rr, cc]) for rr in range(r - radius, r + radius + 1) for cc in range(c - radius, c + radius + 1)
               if 0 <= rr < img.shape[0] and 0 <= cc < img.shape[1])


def test_the_attractor_sphere_and_a_15_cm_arrow_are_on_the_screen(tmp_path):
    xvfb, display = screen_or_skip()
    try:
        env = {**os.environ, "DISPLAY": display, "MUJOCO_GL": "glfw", "PYTHONPATH": str(ROOT)}
        r = subprocess.run([sys.executable, "-m", "tests.sim_bridge.overlay_session", str(tmp_path)], env=env,
                           capture_output=True, text=True, timeout=600, cwd=ROOT)
    finally:
        stop(xvfb)
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads(r.stdout.strip().splitlines()[-1])
    assert not m["blank"]
    from PIL import Image

    from sim_bridge import PandaSim

    img = np.asarray(Image.open(tmp_path / "overlay.png").convert("RGB"))
    wx, wy, ww, wh = m["window"]
    lookat, distance, azimuth, elevation = m["camera"]
    model = PandaSim("free", seed=0).model

    def px(points):
        return project(model, lookat, distance, azimuth, elevation, ww, wh, points) + [wx, wy]

    # the sphere: its colour at its projected centre
    sphere = px([m["attractor"]])[0]
    assert near(img, sphere, green, radius=1), img[int(sphere[1]), int(sphere[0])]
    # the arrow at k_max: green along its projected 15 cm (past the TCP's end, inside the translucent hand),
    # and nothing green a little beyond its tip
    tcp, tip = np.array(m["tcp"]), np.array(m["tip"])
    along = [tcp + s * (tip - tcp) for s in np.linspace(0.2, 0.95, 16)]
    drawn = [near(img, p, green) for p in px(along)]
    assert all(drawn), [(i, px(along)[i].round().tolist(), img[int(px(along)[i][1]), int(px(along)[i][0])].tolist())
                        for i, d in enumerate(drawn) if not d]
    beyond = px([tcp + s * (tip - tcp) for s in (1.12, 1.2, 1.3)])
    assert not any(near(img, p, green) for p in beyond)
    # the demonstration: blue at its points
    assert np.mean([near(img, p, blue) for p in px(m["demo"])]) >= 0.9
