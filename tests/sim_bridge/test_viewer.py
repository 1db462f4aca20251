"""The viewer on a running plant under a virtual display (Xvfb), and the mouse as the teacher's hand.

The test starts Xvfb itself (Debian package ``xvfb``; skipped only when no X server can be
started) and runs ``tests/sim_bridge/viewer_session.py`` in a process of its own with
``MUJOCO_GL=glfw``: a screenshot of the display must show the arm; a drag injected into the
viewer's perturbation moves the TCP in kinesthetic recording, the recording is that motion, and the
trained policy, executed from the start, reproduces it within the tolerance measured below. The
same drag during execution is resisted and the arm returns. The drawing helpers are also tested
without a display.
"""

from __future__ import annotations

import json
import os
import select
import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def xvfb():
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("no X server to start: install Debian's xvfb (.ci/run does)")
    r, w = os.pipe()
    # 640 x 480: MuJoCo's window takes two thirds of the screen, and llvmpipe draws a smaller window with less work
    proc = subprocess.Popen([exe, "-displayfd", str(w), "-screen", "0", "640x480x24", "-nolisten", "tcp"],
                            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    try:
        ready, _, _ = select.select([r], [], [], 30.0)
        number = os.read(r, 64).decode().strip() if ready else ""
        if not number:
            pytest.skip("Xvfb did not start")
        yield f":{number}"
    finally:
        os.close(r)
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


@pytest.mark.slow  # llvmpipe draws every sync: 44 s of CPU in all (97 s when it synced at 30 Hz throughout, 1024x768)
def test_viewer_shows_the_arm_and_the_mouse_teaches_it(xvfb, tmp_path):
    env = {**os.environ, "DISPLAY": xvfb, "MUJOCO_GL": "glfw", "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "tests.sim_bridge.viewer_session", str(tmp_path)], env=env,
                       capture_output=True, text=True, timeout=1800, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads(r.stdout.strip().splitlines()[-1])

    # the screenshot: the window is there and not blank, and the arm's grey links are in it
    from PIL import Image

    img = np.asarray(Image.open(tmp_path / "viewer.png").convert("RGB")).astype(float)
    assert m["screenshot_std"] > 10 and m["syncs"] > 100
    grey = (np.abs(img[..., 0] - img[..., 1]) < 6) & (np.abs(img[..., 1] - img[..., 2]) < 6) & (img[..., 0] > 150)
    assert grey.sum() > 2000, "the white/grey links of the Panda are on the screen"

    # the drag moved the compliant arm with it (measured: 12.66 cm of the mouse's 12.65 cm, at most 1.4 N),
    # and the demonstration is that motion, sample for sample
    assert m["wrench_during_drag_N"] > 0.1
    assert m["tcp_moved_by_drag"] > 0.9 * m["drag"]
    assert m["demo_is_tcp_motion"] < 1e-12
    assert m["demo_path"] > 0.1 and m["demo_samples"] >= 30
    # trained, goal marked where the hand let go, executed from the start: measured 5.7 mm from the
    # demonstrated path at worst and 3.6 mm from its end
    assert m["path_error"] < 0.01 and m["end_error"] < 0.01, m
    # the same drag during execution (10 cm) is resisted: measured 5.0 cm of deviation (7.8 cm with MuJoCo's
    # 30 N spring, before the pull was bounded), and 2.1 cm left 3 s after letting go; a compliant arm would follow the 10 cm
    assert m["disturbance_deviation"] < 0.095 and m["recovered_error"] < 0.04, m


def test_overlay_geoms_without_a_display():
    from sim_bridge import PandaSim
    from sim_bridge.viewer import ARROW_DRAWN, MAX_TRAIL, Overlay, draw_overlay, variance_rgba

    sim = PandaSim("free", seed=0)
    scn = mujoco.MjvScene(sim.model, 1000)
    tcp = sim.state().tcp_pos
    trail = [tcp + [0, 0.001 * i, 0] for i in range(MAX_TRAIL + 50)]
    draw_overlay(scn, tcp, Overlay(attractor=tcp + [0.02, 0, 0], stiffness=np.array([2000.0, 1000.0, 0.0]),
                                   variance=0.25, trail=trail))
    # MAX_TRAIL - 1 segments, the attractor sphere and its line, two arrows (K_z = 0 draws none)
    assert scn.ngeom == MAX_TRAIL - 1 + 2 + 2
    arrows = [scn.geoms[i] for i in range(scn.ngeom) if scn.geoms[i].type == mujoco.mjtGeom.mjGEOM_ARROW]
    lengths = sorted(float(g.size[2]) for g in arrows)
    # drawn 0.15 m long at k_max, K/k_max of it (MuJoCo draws an arrow ARROW_DRAWN of its size[2]; the screen
    # test, test_viewer_overlay.py, measures the drawn length)
    np.testing.assert_allclose(np.array(lengths) * ARROW_DRAWN, [0.075, 0.15], rtol=1e-6)
    np.testing.assert_allclose(variance_rgba(0.25)[:3], [0.25, 0.75, 0.1], rtol=1e-6)
    draw_overlay(scn, tcp, Overlay())
    assert scn.ngeom == 0
