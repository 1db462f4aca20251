"""The plant's viewer hook keeps the demonstration line, draws loaded ones, and resets the scene on Backspace.

Issue #26 items 1, 3 and 6: every safe hold wiped the blue line (the trail was cleared whenever the mode became
kinesthetic again), a loaded model's demonstrations were never drawn, and no viewer key reset the scene. The
hook runs here on a real :class:`sim_bridge.PandaSim` with a stand-in for the window (what it is given to draw
is the oracle) and a stand-in for the Zenoh node.
"""

from __future__ import annotations

import threading

import numpy as np

from services.keys import Keys
from services.plant.service import PlantConfig, PlantService
from services.plant.viewer import ViewerHook
from sim_bridge import SimPlant


class _Window:
    def __init__(self):
        self.overlays, self.perturbed_body, self.wrench, self.hold_mouse, self.running = [], 0, np.zeros(6), False, True

    def update(self, overlay, behind=False):
        self.overlays.append(overlay)

    def close(self):
        pass


class _Node:
    keys = Keys()

    def __init__(self):
        self.handlers = {}

    def sender(self, *_a, **_k):
        class _S:
            def send(self, _msg):
                return 0
        return _S()

    def subscribe(self, key, _kind, handler):
        self.handlers[key] = handler


def _status(node, mode):
    node.handlers[node.keys.policy_status](None, {"mode": mode, "variance": 0.0, "n_points": 0})


def test_a_hold_keeps_the_line_and_the_next_recording_starts_a_new_one():
    plant = SimPlant("free")
    sim, node, win = plant.sim, _Node(), _Window()
    hook = ViewerHook(node, sim, k_max=4000.0, viewer=win)
    _status(node, "recording")
    t = 0.0
    for mode, n in (("kinesthetic", 10), ("hold", 5), ("kinesthetic", 10)):  # a safe hold in the middle
        sim.command(None, None, mode=mode)
        for _ in range(n):
            sim.apply_force([0.0, 5.0, 0.0])
            plant.advance(0.1)
            t += 0.1
            hook.after_step(t, realtime=True)
            assert win.hold_mouse == (mode == "hold")
    assert len(hook.trail) == 20  # every kinesthetic 0.1 s, none lost to the hold
    assert len(win.overlays[-1].trail) == 20
    first = [p.copy() for p in hook.trail]
    _status(node, "training")
    _status(node, "recording")  # another demonstration: the first joins the earlier ones, drawn paler
    hook.after_step(t + 0.1, realtime=True)
    assert len(hook.demos) == 1 and np.array_equal(hook.demos[0], np.asarray(first))
    assert len(win.overlays[-1].demos) == 1 and len(hook.trail) <= 1


def test_a_loaded_models_demonstrations_are_drawn():
    plant = SimPlant("free")
    demo = np.linspace([0.4, 0.0, 0.3], [0.4, 0.2, 0.3], 30)
    win = _Window()
    hook = ViewerHook(_Node(), plant.sim, k_max=4000.0, viewer=win, demos=[demo])
    hook.after_step(0.0, realtime=True)
    np.testing.assert_array_equal(win.overlays[-1].demos[0], demo)


def test_the_policy_line_counts_the_samples_recorded():
    """Issue #26 item 8: the counters of policy/status reach the window's text (they were dropped: 0 samples)."""
    plant, node, win = SimPlant("free"), _Node(), _Window()
    hook = ViewerHook(node, plant.sim, k_max=4000.0, viewer=win)
    node.handlers[node.keys.policy_status](None, {"mode": "recording", "variance": 0.0, "n_points": 0,
                                                  "counters": {"samples_recorded": 37}})
    hook.after_step(0.1, realtime=True)
    assert ("policy", "recording  (37 samples)") in win.overlays[-1].text


def test_the_hand_line_shows_the_pick_scenes_width_and_target():
    """Issue #30: the corner's text tells the hand's width (the state's ``gripper_width``) and the commanded width;
    a scene without a hand has no such line."""
    plant, win = SimPlant("pick"), _Window()
    hook = ViewerHook(_Node(), plant.sim, k_max=4000.0, viewer=win)
    hook.after_step(0.0, realtime=True)
    assert ("hand", "80.0 mm  (target 80.0 mm)") in win.overlays[-1].text
    plant.sim.set_gripper(0.03)
    plant.advance(0.2)  # closing at 0.1 m/s: about 6 cm by now
    hook.after_step(0.2, realtime=True)
    width = plant.reading()["gripper_width"]
    assert 0.04 < width < 0.075
    assert ("hand", f"{1000 * width:.1f} mm  (target 30.0 mm)") in win.overlays[-1].text
    free, win = SimPlant("free"), _Window()
    ViewerHook(_Node(), free.sim, k_max=4000.0, viewer=win).after_step(0.0, realtime=True)
    assert [name for name, _ in win.overlays[-1].text] == ["policy", "plant"]


def test_a_model_loaded_later_replaces_the_demonstrations_drawn(tmp_path):
    """Issue #26 item 3: ``model_loaded`` (``ilosa ctl load``) draws the demonstrations kept beside that model."""
    from ilosa import PolicyConfig
    from services.policy.demos import Demonstration, demos_path_for, save_demos

    plant, node, win = SimPlant("free"), _Node(), _Window()
    old = np.linspace([0.4, 0.0, 0.3], [0.4, 0.2, 0.3], 30)
    hook = ViewerHook(node, plant.sim, k_max=4000.0, viewer=win, demos=[old])
    new = np.linspace([0.5, 0.0, 0.2], [0.5, -0.2, 0.2], 12)
    save_demos(demos_path_for(tmp_path / "m.npz"), [Demonstration(t=np.arange(12) * 0.1, x=new, q=np.zeros((12, 7)))],
               PolicyConfig(), 0)
    event = node.handlers[node.keys.events("policy")]
    event(None, {"name": "model_loaded", "detail": {"path": str(tmp_path / "none.npz")}})  # nothing beside it
    event(None, {"name": "recording_started", "detail": {}})
    hook.after_step(0.1, realtime=True)
    np.testing.assert_array_equal(win.overlays[-1].demos[0], old)
    event(None, {"name": "model_loaded", "detail": {"path": str(tmp_path / "m.npz"), "n_points": 12}})
    hook.after_step(0.2, realtime=True)
    assert len(win.overlays[-1].demos) == 1
    np.testing.assert_array_equal(win.overlays[-1].demos[0], new)


def test_backspace_calls_the_reset():
    plant = SimPlant("free")
    resets = []
    hook = ViewerHook(_Node(), plant.sim, k_max=4000.0, viewer=_Window(), on_reset=lambda: resets.append(1))
    hook._on_key("reset")  # what the window's thread does for Backspace (sim_bridge.viewer.GLFW_KEYS)
    hook.after_step(0.5, realtime=True)
    assert resets == [1] and hook.resets == 1

    from sim_bridge.viewer import GLFW_KEYS

    assert GLFW_KEYS[259] == "reset"  # GLFW_KEY_BACKSPACE


def test_the_plant_service_runs_a_requested_reset_on_its_thread():
    from tests.services.procs import Mesh

    plant = SimPlant("free")
    start = plant.reading()["tcp_pos"].copy()
    plant.sim.command(None, None, mode="kinesthetic")
    plant.sim.apply_force([0.0, 20.0, 0.0])
    plant.advance(0.5)
    moved = plant.reading()["tcp_pos"].copy()
    assert np.linalg.norm(moved - start) > 0.05
    from services.session import Node

    mesh = Mesh(1)
    node = Node("plant", mesh.options(0))
    try:
        service = PlantService(node, plant, PlantConfig(scene="free", max_time_s=plant.time + 0.05))
        service.request_reset()  # what the viewer's Backspace calls (on_reset)
        service.run(threading.Event())
    finally:
        node.close()
    assert np.linalg.norm(plant.reading()["tcp_pos"] - start) < 1e-3  # back at the start


def test_the_viewer_on_a_lockstep_plant_says_to_teach_by_hand_in_realtime():
    """Issue #26 item 1: the README's fallback, lockstep with the viewer, crawled (1.5 Hz); the README now says
    to teach by hand in realtime, and so does the plant when it is started that way (here with no display, so
    it also ends at once: one line, exit 2)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from services.launcher import free_ports

    root = Path(__file__).resolve().parents[2]
    port, = free_ports(1)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "services.plant", "--scene", "free", "--clock", "lockstep",
                        "--viewer", "--listen", f"tcp/127.0.0.1:{port}"], cwd=root,
                       env={**env, "PYTHONPATH": str(root)}, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "--viewer with --clock lockstep" in r.stderr and "use --clock realtime" in r.stderr, r.stderr
