"""A person teaches the simulated arm with the mouse on a busy machine: no safe hold, and the whole drag drawn.

Issue #26 item 1. Real processes on 127.0.0.1 (the plant with ``--viewer`` under Xvfb, realtime clock, and
the policy server), two busy loops beside them (bounded: each ends after ``BUSY_S`` and is ended by its
handle), and real X events from xdotool, as the findings did: a double-click on the hand in the middle of
the window, then Ctrl + right-drag. Before the fix the plant entered ``command_timeout`` holds many times a
minute under such load, and each hold wiped the demonstration line.

Oracles: the plant's own state stream (``safe_hold`` in every state and the ``safe_hold_entered`` events
after recording started), and the screen: every point of the demonstration (the TCP positions the plant
published while kinesthetic, every 0.1 s of robot time), projected with MuJoCo's camera, must be drawn in
the trail's blue.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from sim_bridge.viewer import TCP_SPEED_LIMIT
from tests.services.procs import Inbox, Mesh, wait_alive

from .xscreen import camera_position, hidden, project, screen_or_skip, screenshot, stop, viewer_window, xdo

BUSY_S = 240.0  # each busy loop ends by itself after this long [s]
BUSY = f"import time\nt = time.monotonic()\nwhile time.monotonic() - t < {BUSY_S}:\n    pass\n"


def bluish(img: np.ndarray) -> np.ndarray:
    """Pixels of the trail's blue (0.1, 0.4, 1.0), lit or shaded: blue well above red and above green.

    Shaded to a quarter of its light, that blue is about (6, 26, 64): a rising end of the trail, lit from above,
    was drawn that dark, so the blue channel's own floor is 60, not more. Nothing else in the scene has blue
    over red by 60 (the floor is brown, the arm grey, the background black)."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (b > 60) & (b > r + 50) & (b > g + 25)


def window_camera(log_path, timeout: float = 120.0):
    """The viewer's camera, from the plant's log line ``viewer camera: lookat x,y,z distance d azimuth a
    elevation e`` (written at the first sync and whenever it changes)."""
    import re

    deadline = time.monotonic() + timeout
    pattern = re.compile(r"viewer camera: lookat (\S+) distance (\S+) azimuth (\S+) elevation (\S+)")
    while time.monotonic() < deadline:
        found = pattern.findall(log_path.read_text()) if log_path.exists() else []
        if found:  # the latest
            lookat, distance, azimuth, elevation = found[-1]
            return [float(v) for v in lookat.split(",")], float(distance), float(azimuth), float(elevation)
        time.sleep(0.5)
    raise RuntimeError("the plant did not log the viewer's camera")


def hand_pixel(sim, cam, width: int, height: int) -> tuple[float, float]:
    """A pixel (column, row) of the window at which a double-click selects the hand (``mujoco.mjv_select``)."""
    import mujoco

    m, d, hand = sim.model, sim.data, sim._h.body
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == hand]
    box = max(geoms, key=lambda g: float(np.prod(m.geom_size[g])))
    c = mujoco.MjvCamera()
    c.lookat[:], (c.distance, c.azimuth, c.elevation) = cam[0], cam[1:]
    opt, scn = mujoco.MjvOption(), mujoco.MjvScene(m, 2000)
    mujoco.mjv_updateScene(m, d, opt, None, c, int(mujoco.mjtCatBit.mjCAT_ALL), scn)
    for dz in (-0.02, -0.01, 0.0):
        for dy in (0.0, -0.04, 0.04):
            u, v = project(m, *cam, width, height, [d.geom_xpos[box] + [0.0, dy, dz]])[0]
            out = [np.zeros(3), np.zeros(1, np.int32), np.zeros(1, np.int32), np.zeros(1, np.int32)]
            if mujoco.mjv_select(m, d, opt, width / height, u / width, 1 - v / height, scn, *out) == hand:
                return u, v
    raise AssertionError("no point of the hand's box is selectable from this camera")


def wait_log(log_path, text: str, timeout: float) -> bool:
    """True once ``text`` is in the log at ``log_path``, False after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log_path.exists() and text in log_path.read_text():
            return True
        time.sleep(0.25)
    return False


def drawn(img: np.ndarray, px: np.ndarray) -> list[bool]:
    """For each pixel (column, row) of ``px``: is the trail's blue within 4 pixels of it?"""
    blue = bluish(img)
    out = []
    for cu, cv in px:
        r0, c0 = int(round(cv)), int(round(cu))
        out.append(bool(blue[max(r0 - 4, 0):r0 + 5, max(c0 - 4, 0):c0 + 5].any()))
    return out


@pytest.mark.slow
def test_a_mouse_drag_under_load_gives_no_hold_and_a_trail_of_the_whole_drag(tmp_path, monkeypatch):
    xvfb, display = screen_or_skip()
    monkeypatch.setenv("DISPLAY", display)
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    mesh = Mesh(2)
    busy: list[subprocess.Popen] = []
    try:
        mesh.start(0, "services.plant", "--scene", "free", "--clock", "realtime", "--viewer",
                   log=tmp_path / "plant.log")
        mesh.start(1, "services.policy.server", "--clock", "realtime", "--model", str(tmp_path / "m.npz"),
                   "--data-dir", str(tmp_path), log=tmp_path / "policy.log")
        with mesh.node() as node:
            states, events, status = Inbox(), Inbox(), Inbox()
            node.subscribe(node.keys.state, "state", states)
            node.subscribe(node.keys.events("plant"), "event", events)
            node.subscribe(node.keys.plant_status, "plant_status", status)
            wait_alive(node, ["plant", "policy"], timeout=120)
            win, wx, wy, ww, wh = viewer_window(display)
            cam = window_camera(tmp_path / "plant.log")  # the camera the window shows (the plant logs it)
            busy = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(2)]

            assert node.request(node.keys.policy_ctl("record"), timeout=30)["ok"]
            _, first = states.wait_for(lambda k, m: m["mode"] == "kinesthetic" and not m["safe_hold"], timeout=60)
            n_rec, n_ev = len(states.snapshot()), len(events.snapshot())

            # a point of the hand's box that MuJoCo's own selection (mjv_select, at this camera and window) gives as
            # the hand: from this camera link 7 hides the box's middle
            from sim_bridge import PandaSim

            sim = PandaSim("free", seed=0)
            u, v = hand_pixel(sim, cam, ww, wh)
            assert 0 < u < ww and 0 < v < wh
            xdo(display, "mousemove", "--window", win, str(int(u)), str(int(v)))
            from PIL import Image

            Image.fromarray(screenshot(display)).save(tmp_path / "before_click.png")
            # double-click: select the hand (the plant logs the selection; a window that draws a frame in more than
            # MuJoCo's double-click time on a busy machine may take two clicks for two single ones: again, at most 5)
            for _ in range(5):
                xdo(display, "click", "--repeat", "2", "--delay", "80", "1")
                if wait_log(tmp_path / "plant.log", "viewer: link hand selected", 10.0):
                    break
            else:
                raise AssertionError("the double-click on the hand did not select it (5 tries)")
            Image.fromarray(screenshot(display)).save(tmp_path / "after_click.png")
            # Ctrl + right-drag: 160 px to the right and 60 px up, in 40 steps 100 ms apart, one xdotool for all of it
            # (a process per step cost more than the step on a busy machine). A busy plant draws a frame about once a
            # second and advances a tick or two between frames, so the mouse point jumps far in robot time: before
            # the mouse's pull was evaluated in robot time with a bounded force (sim_bridge.hand.pull_wrench) the
            # hand reached 0.50-0.53 m/s, over the envelope's TCP speed limit, and the arm entered a speed_limit hold
            # (with steps 50 or 100 ms apart alike). The 4 s drag gives such a window several frames to see it: at
            # load 25 a 2 s drag was once over between two frames, and nothing pulled
            steps = []
            for i in range(1, 41):
                steps += ["mousemove", "--window", win, str(int(u) + 4 * i), str(int(v) - int(1.5 * i)), "sleep", "0.1"]
            xdo(display, "keydown", "ctrl", "mousedown", "3", *steps, "mouseup", "3", "keyup", "ctrl")
            t_up = states.snapshot()[-1][1]["t"]
            states.wait_for(lambda k, m: m["t"] > t_up + 1.0, timeout=120, start=n_rec)  # 1 s of robot time on
            rec = [m for _, m in states.snapshot()[n_rec:]]
            statuses = [m for _, m in status.snapshot()]
            kin = [m for m in rec if m["mode"] == "kinesthetic"]
            samples, last = [], -np.inf  # the points the viewer keeps, every 0.1 s of robot time
            for m in kin:
                if m["t"] - last >= 0.1 - 1e-9:
                    samples.append(m["tcp_pos"])
                    last = m["t"]
            # a plant behind the wall clock syncs its window once a second (sim_bridge.viewer.MAX_SKIP_S): look
            # again, at most 30 times, until the window shows the arm where it came to rest (with the camera the
            # window has now: the plant logs it when it changes)
            # the arm as it is now hides some points (link 7 in front of the hand, from this camera): those need not
            # be seen (mj_ray from the camera at the arm's pose of the last state; the hand itself is translucent)
            import mujoco

            pose = mujoco.MjData(sim.model)
            pose.qpos[sim._qs] = states.snapshot()[-1][1]["q"]
            mujoco.mj_forward(sim.model, pose)
            for _ in range(30):
                cam = window_camera(tmp_path / "plant.log")
                eye = camera_position(sim.model, *cam)
                visible = [p for p in samples if not hidden(sim.model, pose, eye, p, sim._h.body)]
                img = screenshot(display)
                px = project(sim.model, *cam, ww, wh, np.array(visible)) + [wx, wy]
                if np.mean(drawn(img, px)) >= 0.9:
                    break
                time.sleep(1.0)

            # Backspace in the window: the scene is reset (item 6), the demonstration line stays
            n_reset = len(events.snapshot())
            try:
                xdo(display, "windowfocus", win)
            except RuntimeError:  # no window manager: the pointer is in the window, which has the focus
                pass
            xdo(display, "key", "BackSpace")
            events.wait_for(lambda k, m: m["name"] == "scene_reset", timeout=60, start=n_reset)
            n_after = len(states.snapshot())
            _, back = states.wait_for(lambda k, m: True, timeout=60, start=n_after)
            for _ in range(30):  # as above: until the window has synced the reset (the arm moved back)
                time.sleep(1.0)
                img_after = screenshot(display)
                if np.mean(drawn(img_after, px)) >= 0.7 and np.abs(img_after.astype(int) - img).sum() > 0:
                    break
        from PIL import Image

        Image.fromarray(img).save(tmp_path / "viewer.png")

        # no hold while the person taught, although the machine was busy
        assert not any(m["safe_hold"] for m in rec), [m["hold_reason"] for m in rec if m["safe_hold"]][:3]
        assert not [m for _, m in events.snapshot()[n_ev:] if m["name"] == "safe_hold_entered"]
        peak = max(float(np.linalg.norm(m["twist"][:3])) for m in rec)  # the TCP's speed, robot time
        assert peak < TCP_SPEED_LIMIT, peak
        path = np.array([m["tcp_pos"] for m in kin])
        moved = float(np.linalg.norm(path[-1] - path[0]))
        assert moved > 0.05, f"the drag moved the hand {moved:.3f} m"

        # the trail: every demonstration point the viewer keeps (every 0.1 s of robot time) is drawn in blue
        hits = drawn(img, px)
        assert np.mean(hits) >= 0.9, (np.mean(hits), len(hits), moved, [i for i, h in enumerate(hits) if not h])
        # after the reset the arm is back at the start and the line is still there
        assert np.linalg.norm(np.asarray(back["tcp_pos"]) - np.asarray(first["tcp_pos"])) < 0.01
        after = drawn(img_after, px)
        assert np.mean(after) >= 0.7, after  # (the hand, back at the start, covers its first points)
        counters = statuses[-1]["counters"] if statuses else {}
        assert len(visible) >= 0.7 * len(samples)  # the arm hides a few at most
        print(f"drag {moved:.3f} m, peak TCP speed {peak:.3f} m/s, {len(samples)} trail points, {len(visible)} in view, {np.mean(hits):.2f} drawn, "
              f"stalled ticks {counters.get('stalled_ticks')}, ticks {counters.get('ticks')}")
    finally:
        for p in busy:
            p.kill()
            p.wait(timeout=10)
        mesh.stop()
        stop(xvfb)
