"""Helpers for tests that act on the viewer as a person does: an X server, real X events, pixels of the screen.

``start_xvfb()`` starts Xvfb (``-displayfd``: it names its own free display); ``screen_or_skip()`` does that for a
test that also sends X events, and skips it when Xvfb or xdotool is missing; ``xdo(display, *args)`` runs
xdotool; ``viewer_window(display)`` finds MuJoCo's window and its geometry; ``project`` maps a point of
the world to a pixel of that window with MuJoCo's own free camera (``mjv_updateScene`` gives the camera's
frustum; MuJoCo widens it to the window's aspect ratio), the oracle for where something must be drawn.
"""

from __future__ import annotations

import os
import select
import shutil
import subprocess
import time

import mujoco
import numpy as np
import pytest


def start_xvfb(size: str = "1024x768x24") -> tuple[subprocess.Popen, str] | None:
    """An Xvfb process and its display name, or None when no X server can be started."""
    exe = shutil.which("Xvfb")
    if exe is None:
        return None
    r, w = os.pipe()
    proc = subprocess.Popen([exe, "-displayfd", str(w), "-screen", "0", size, "-nolisten", "tcp"],
                            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    proc.displayfd = r  # kept open while the server runs: Xvfb writes its number again at every reset
    ready, _, _ = select.select([r], [], [], 30.0)
    number = os.read(r, 64).decode().strip() if ready else ""
    if not number:
        stop(proc)
        return None
    return proc, f":{number}"


def screen_or_skip(size: str = "1024x768x24") -> tuple[subprocess.Popen, str]:
    """:func:`start_xvfb` for a test that drives the screen with xdotool: skipped, naming the Debian package, when
    either program is missing or the server does not start."""
    if shutil.which("xdotool") is None:
        pytest.skip("no xdotool: install Debian's xdotool (.ci/run does)")
    x = start_xvfb(size)
    if x is None:
        pytest.skip("no X server to start: install Debian's xvfb (.ci/run does)")
    return x


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)
    fd = getattr(proc, "displayfd", None)
    if fd is not None:
        os.close(fd)
        proc.displayfd = None


def xdo(display: str, *args: str) -> str:
    r = subprocess.run(["xdotool", *args], env={**os.environ, "DISPLAY": display}, capture_output=True,
                       text=True, timeout=30)
    if r.returncode != 0:
        raise RuntimeError(f"xdotool {' '.join(args)}: {r.stderr.strip()}")
    return r.stdout


def viewer_window(display: str, timeout: float = 120.0) -> tuple[str, int, int, int, int]:
    """MuJoCo's viewer window: (id, x, y, width, height), waiting for it at most ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            ids = xdo(display, "search", "--onlyvisible", "--name", "MuJoCo").split()
        except RuntimeError:
            ids = []
        if ids:
            geo = dict(line.split("=", 1) for line in xdo(display, "getwindowgeometry", "--shell", ids[0]).split())
            return ids[0], int(geo["X"]), int(geo["Y"]), int(geo["WIDTH"]), int(geo["HEIGHT"])
        time.sleep(0.5)
    raise RuntimeError("the viewer window did not appear")


def _scene(model: mujoco.MjModel, lookat, distance: float, azimuth: float, elevation: float) -> mujoco.MjvScene:
    """A scene seen through MuJoCo's free camera (lookat, distance, azimuth, elevation); its ``camera`` holds
    the two eyes (``mjvGLCamera``)."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:], cam.distance, cam.azimuth, cam.elevation = lookat, distance, azimuth, elevation
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    scn = mujoco.MjvScene(model, 100)
    mujoco.mjv_updateScene(model, data, mujoco.MjvOption(), None, cam, int(mujoco.mjtCatBit.mjCAT_ALL), scn)
    return scn


def project(model: mujoco.MjModel, lookat, distance: float, azimuth: float, elevation: float,
            width: int, height: int, points) -> np.ndarray:
    """Pixels (N, 2) (column, row from the top left) of world points (N, 3) [m] in a window of ``width`` x
    ``height`` looking through MuJoCo's free camera (lookat, distance, azimuth, elevation)."""
    scn = _scene(model, lookat, distance, azimuth, elevation)
    c0, c1 = scn.camera[0], scn.camera[1]  # the two eyes; a mono view is their average (mjv_averageCamera)
    pos = (np.array(c0.pos) + np.array(c1.pos)) / 2
    fwd, up = np.array(c0.forward), np.array(c0.up)
    right = np.cross(fwd, up)
    near, bottom, top = c0.frustum_near, c0.frustum_bottom, c0.frustum_top
    half_w = (top - bottom) / 2 * width / height  # frustum_width 0: MuJoCo uses the viewport's aspect ratio
    centre = (c0.frustum_center + c1.frustum_center) / 2
    p = np.atleast_2d(np.asarray(points, dtype=float)) - pos
    z = p @ fwd
    xn, yn = (p @ right) * near / z, (p @ up) * near / z
    u = (xn - (centre - half_w)) / (2 * half_w) * width
    v = (top - yn) / (top - bottom) * height
    return np.stack([u, v], axis=1)


def camera_position(model: mujoco.MjModel, lookat, distance: float, azimuth: float, elevation: float) -> np.ndarray:
    """Where MuJoCo's free camera is (3,) [m] (the mean of its two eyes, as a mono view renders)."""
    scn = _scene(model, lookat, distance, azimuth, elevation)
    return (np.array(scn.camera[0].pos) + np.array(scn.camera[1].pos)) / 2


def hidden(model: mujoco.MjModel, data: mujoco.MjData, eye: np.ndarray, point, exclude_body: int) -> bool:
    """Is ``point`` (3,) hidden from ``eye`` (3,) behind a geom of the arm in ``data``'s pose (``mj_ray``; the
    geoms of ``exclude_body``, drawn translucent, do not hide)?"""
    vec = np.asarray(point, dtype=float) - eye
    dist = float(np.linalg.norm(vec))
    geomid = np.zeros(1, np.int32)
    hit = mujoco.mj_ray(model, data, eye, vec / dist, None, 0, exclude_body, geomid)
    return 0 <= hit < dist - 0.01


def screenshot(display: str) -> np.ndarray:
    """The whole X screen, (H, W, 3) uint8."""
    from PIL import ImageGrab

    return np.asarray(ImageGrab.grab(xdisplay=display).convert("RGB"))
