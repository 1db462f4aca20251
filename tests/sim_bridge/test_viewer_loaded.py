"""The viewer counts the samples it records and draws a model that ``ilosa ctl load`` loads later, on the screen.

Issue #26 items 3 and 8: after a drag by hand a screenshot said ``recording (0 samples)`` (the viewer kept the
policy's mode but dropped the counters of ``policy/status``), and a model loaded while the viewer was open was
never drawn (only ``--viewer-demos`` at start-up was). Real processes on 127.0.0.1: the plant with ``--viewer``
under Xvfb and the policy server; the commands are ``ilosa ctl`` as a person types them.

Oracles: the text the window was handed (the plant logs it as ``viewer text: ...`` when it changes) says a
number of samples above 0 while recording, and the policy's own ``samples_recorded`` is above 0 then too; the
screen: every point of the loaded model's demonstration, projected with MuJoCo's camera at the window's camera,
is drawn in blue after ``ilosa ctl load`` and was not before.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.services.procs import Inbox, Mesh, wait_alive

from .test_viewer_by_hand import drawn, wait_log, window_camera
from .xscreen import project, screen_or_skip, screenshot, stop, viewer_window

ROOT = Path(__file__).resolve().parents[2]


def ctl(endpoint: str, *verb: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", "ctl", *verb, "--connect", endpoint, "--timeout",
                           "60"], cwd=ROOT, capture_output=True, text=True, timeout=120)


def taught_model(out: Path, start: np.ndarray) -> np.ndarray:
    """A model file ``out/taught.npz`` with its demonstration beside it (what ``ilosa ctl save`` writes): a 20 cm
    line in front of and below the hand's start; returns that line (N, 3) [m]."""
    from ilosa import PolicyConfig
    from services.policy.demos import Demonstration, demos_path_for, save_demos
    from services.policy.teaching import train_policy

    x = np.array([start + [0.0, -0.2 + 0.01 * i, -0.12] for i in range(21)])
    demo = Demonstration(t=np.arange(len(x)) * 0.1, x=x, q=np.zeros((len(x), 7)))
    config = PolicyConfig(n_restarts=1)
    train_policy([demo], config, 0).save(out / "taught.npz")
    save_demos(demos_path_for(out / "taught.npz"), [demo], config, 0)
    return x


@pytest.mark.slow
def test_the_viewer_counts_recorded_samples_and_draws_a_model_loaded_later(tmp_path, monkeypatch):
    xvfb, display = screen_or_skip("800x600x24")
    monkeypatch.setenv("DISPLAY", display)
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    from sim_bridge import PandaSim

    sim = PandaSim("free", seed=0)
    line = taught_model(tmp_path, sim.state().tcp_pos)
    plant_log = tmp_path / "plant.log"
    mesh = Mesh(2)
    try:
        mesh.start(0, "services.plant", "--scene", "free", "--clock", "realtime", "--viewer", log=plant_log)
        mesh.start(1, "services.policy.server", "--clock", "realtime", "--data-dir", str(tmp_path),
                   log=tmp_path / "policy.log")
        with mesh.node() as node:
            status = Inbox()
            node.subscribe(node.keys.policy_status, "policy_status", status)
            wait_alive(node, ["plant", "policy"], timeout=120)
            _, wx, wy, ww, wh = viewer_window(display)
            cam = window_camera(plant_log)

            # item 8: recording, the window says how many samples it has (the number the policy reports)
            r = ctl(mesh.endpoints[0], "record")
            assert r.returncode == 0, r.stderr
            status.wait_for(lambda k, m: m["mode"] == "recording" and m["counters"]["samples_recorded"] > 0,
                            timeout=60)
            assert wait_log(plant_log, "viewer text: policy: recording", 60.0)
            pattern = re.compile(r"viewer text: policy: recording  \((\d+) samples\)")
            deadline = time.monotonic() + 60.0
            counts: list[int] = []
            while time.monotonic() < deadline and not any(n > 0 for n in counts):
                counts = [int(n) for n in pattern.findall(plant_log.read_text())]
                time.sleep(0.5)
            assert counts and max(counts) > 0, counts
            r = ctl(mesh.endpoints[0], "discard")
            assert r.returncode == 0, r.stderr

            # item 3: the model loaded now is drawn (the window syncs at least once a second; look at most 30 times)
            px = project(sim.model, *cam, ww, wh, line) + [wx, wy]
            before = np.mean(drawn(screenshot(display), px))
            r = ctl(mesh.endpoints[0], "load", "taught.npz")
            assert r.returncode == 0, r.stderr
            for _ in range(30):
                time.sleep(1.0)
                cam = window_camera(plant_log)
                px = project(sim.model, *cam, ww, wh, line) + [wx, wy]
                img = screenshot(display)
                if np.mean(drawn(img, px)) >= 0.9:
                    break
        from PIL import Image

        Image.fromarray(img).save(tmp_path / "loaded.png")
        assert before < 0.5, before  # the line was not there before the load
        hits = drawn(img, px)
        assert np.mean(hits) >= 0.9, (np.mean(hits), [i for i, h in enumerate(hits) if not h])
    finally:
        mesh.stop()
        stop(xvfb)
