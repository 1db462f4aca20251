"""``ilosa plant --viewer``: the passive viewer on the running plant, fed from the wire, with its keys as a device.

:class:`ViewerHook` sits in the plant process. The plant's loop calls :meth:`ViewerHook.after_step` after
every command period; the hook reads the command in force from the simulator, tells whether a
realtime loop is behind the wall clock (then the window is not synced), and builds the :class:`sim_bridge.viewer.Overlay` (the commanded attractor and stiffness, the
policy's mode and variance from ``policy/status``, the TCP positions while the plant is in
``kinesthetic`` mode, i.e. the demonstration being recorded, at most every 0.1 s of robot time) and
hands it to :class:`sim_bridge.viewer.PlantViewer`, which syncs the window at most 30 times a
second and never when the loop is behind (a simulator whose clock stands still for a late policy is
not behind: it has time to spare).

The demonstration line is never wiped: a safe hold or training leaves it as it is; when the policy starts
the next recording (``policy/status`` mode becoming ``recording``) or the scene is reset (simulated time
starts again), it joins the earlier demonstrations of the session, which stay drawn, paler (the last :data:`MAX_DEMOS`), as do those of a model given
with ``--viewer-demos`` (a demonstrations file, :mod:`services.policy.demos`; ``ilosa up --load`` passes the one
beside the model). A model the policy loads later (``ilosa ctl load``: its ``model_loaded`` event names the file)
replaces them with the demonstrations kept beside it, as it replaces the policy's data.
In a scene with the hand's actuated fingers (``pick``) the corner's text has a ``hand`` line: the measured
width and the commanded one (:func:`hand_line`); the fingers themselves are model geoms, drawn as the arm is.

The window's keys are a correction device (:mod:`teleop.keyboard`): arrows, PageUp/PageDown, space and
Enter publish ``teleop/feedback`` and ``teleop/buttons`` exactly as ``ilosa teleop --device
keyboard`` does (``source: device``; feedback at the mapping's rate while a key is held, and one zero
message when it is released). Backspace resets the scene (arm and scene back at the start, as
``sim/ctl/reset`` does), through ``on_reset``.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable, Sequence

import numpy as np

from teleop.backend import Buttons, Motion
from teleop.keyboard import KeyState
from teleop.mapping import MappingConfig, button_events, map_axes

from ..session import Node

log = logging.getLogger("ilosa.plant.viewer")

#: spacing of the drawn demonstration points [s of robot time]
TRAIL_PERIOD_S = 0.1
#: earlier demonstrations drawn at most (besides the one being recorded)
MAX_DEMOS = 20


def policy_line(pol: dict) -> str:
    """The overlay's policy line from the newest ``policy/status``: samples while recording, optimiser runs and the
    best log-likelihood while training, else the trained points."""
    mode, counters = pol.get("mode", "?"), pol.get("counters") or {}
    if mode == "recording":
        return f"recording  ({counters.get('samples_recorded', 0)} samples)"
    if mode == "training" and counters.get("training_runs"):
        return (f"training  (run {counters.get('training_runs_done', 0)} of {counters['training_runs']}, "
                f"log-likelihood {counters.get('training_log_likelihood', 0.0):.4g})")
    return f"{mode}  ({pol.get('n_points', 0)} points)"


def hand_line(width: float, target: float) -> str:
    """The overlay's hand line: the measured width and the commanded one [m], in mm (a grasp commands 0 mm:
    the fingers stop where the object is)."""
    return f"{1000 * width:.1f} mm  (target {1000 * target:.1f} mm)"


def loaded_demos(model_path: str) -> list[np.ndarray] | None:
    """The demonstrations (each (N_i, 3) [m]) kept beside the model file ``model_path``
    (``<model>.demos.npz``, :mod:`services.policy.demos`), or None when there is no such regular file or it cannot be
    read (logged: the viewer goes on drawing what it drew)."""
    from ..policy.demos import DemoFileError, demos_path_for, load_demos

    path = demos_path_for(model_path)
    if not path.is_file():  # none kept (a model saved without them), or not a regular file (a FIFO would block)
        return None
    try:
        return [np.asarray(d.x, dtype=float) for d in load_demos(path).demos]
    except DemoFileError as exc:
        log.warning("viewer: the loaded model's demonstrations are not drawn: %s", exc)
        return None


class ViewerHook:
    """The viewer of one plant process (see the module docstring)."""

    def __init__(self, node: Node, sim: Any, k_max: float, mapping: MappingConfig = MappingConfig(),
                 viewer: Any = None, on_reset: Callable[[], None] | None = None,
                 demos: Sequence[np.ndarray] = ()) -> None:
        from sim_bridge.viewer import PlantViewer

        self.node, self.sim, self.k_max, self.mapping = node, sim, float(k_max), mapping
        self.on_reset = on_reset
        self._lock = threading.Lock()
        self._policy: dict[str, Any] = {}
        self.trail: list[np.ndarray] = []  # the demonstration being (or last) recorded
        self.demos: list[np.ndarray] = [np.asarray(d, dtype=float) for d in demos][-MAX_DEMOS:]  # earlier ones
        self._recording = False  # the policy's mode, as policy/status last said
        self._new_recording = False
        self._loaded: list[np.ndarray] | None = None  # the demonstrations of a model loaded since the last step
        self._last_trail_t = -np.inf
        self._sim_t = float(sim.data.time)
        self.resets = 0
        self.keys = KeyState(mapping)
        self._pending: list[str] = []
        self._mask = 0
        self._buttons_seq = -1
        self._deflection = np.zeros(3)
        self._next_feedback = 0.0
        self._anchor: tuple[float, float] | None = None  # (wall, robot) time the pacing is measured from
        k = node.keys
        self.feedback = node.sender(k.teleop_feedback, "feedback")
        self.buttons = node.sender(k.teleop_buttons, "buttons", block=True)
        node.subscribe(k.policy_status, "policy_status", self._on_status)
        node.subscribe(k.events("policy"), "event", self._on_policy_event)
        self.viewer = viewer or PlantViewer(sim, key_callback=self._on_key)
        log.info("viewer open: double-click a link and Ctrl + right-drag to move it; keys: arrows, "
                 "PageUp/PageDown, space = goal, Enter = toggle, Backspace = reset the scene")

    def _on_status(self, _key: str, msg: dict) -> None:
        with self._lock:
            # the counters too: the policy line shows the samples recorded and the training's progress from them
            self._policy = {"mode": msg["mode"], "variance": float(msg["variance"]), "n_points": msg["n_points"],
                            "counters": dict(msg.get("counters") or {})}
            recording = msg["mode"] == "recording"
            if recording and not self._recording:
                self._new_recording = True
            self._recording = recording

    def _on_policy_event(self, _key: str, msg: dict) -> None:
        """``model_loaded`` (``ilosa ctl load``, Foxglove): draw the demonstrations kept beside that model instead."""
        path = (msg.get("detail") or {}).get("path") if msg.get("name") == "model_loaded" else None
        if not isinstance(path, str) or not path:
            return
        demos = loaded_demos(path)
        if demos is None:
            return
        with self._lock:
            self._loaded = demos

    def _on_key(self, name: str) -> None:  # the window's thread
        with self._lock:
            self._pending.append(name)

    # -- the plant's loop ---------------------------------------------------------------------
    def after_step(self, robot_t: float, realtime: bool, stalled: bool = False) -> None:
        """Called by the plant after every command period at robot time ``robot_t`` [s]; ``stalled``: the
        simulator's clock stood still this period, waiting for the policy (so the loop is not behind)."""
        self._keys_to_wire(robot_t)
        now = time.monotonic()
        if stalled or self._anchor is None or now - self._anchor[0] - (robot_t - self._anchor[1]) > 0.5:
            self._anchor = (now, robot_t)  # (re)anchored at the start, after a resync and while the clock waits
        behind = realtime and not stalled and now - self._anchor[0] > robot_t - self._anchor[1] + 0.02
        cmd = self.sim.current_command
        with self._lock:
            pol = dict(self._policy)
            new_recording, self._new_recording = self._new_recording, False
            loaded, self._loaded = self._loaded, None
        if loaded is not None:  # the policy's data are now the loaded model's: so is what is drawn
            self.demos, self.trail, self._last_trail_t = loaded[-MAX_DEMOS:], [], -np.inf
        sim_t = float(self.sim.data.time)
        reset, self._sim_t = sim_t < self._sim_t, sim_t  # the scene was reset (simulated time starts again)
        if new_recording or reset:  # another demonstration, or a jump back to the start: the line so far is kept
            if len(self.trail) > 1:  # with the earlier ones
                self.demos = (self.demos + [np.asarray(self.trail)])[-MAX_DEMOS:]
            self.trail, self._last_trail_t = [], -np.inf
        if cmd.mode == "kinesthetic" and robot_t - self._last_trail_t >= TRAIL_PERIOD_S - 1e-9:
            self.trail.append(self.sim.data.site_xpos[self.sim._h.site].copy())
            self._last_trail_t = robot_t
        from sim_bridge.viewer import Overlay

        impedance = cmd.mode == "impedance"
        text = [("policy", policy_line(pol)), ("plant", cmd.mode)]
        fingers = getattr(self.sim, "fingers", None)
        if fingers is not None:  # a scene with the hand's actuated fingers: its width and the commanded one
            text.append(("hand", hand_line(fingers.width(self.sim.data), fingers.target)))
        if self.viewer.perturbed_body:
            text.append(("mouse", f"{np.linalg.norm(self.viewer.wrench[:3]):.1f} N"))
        self.viewer.hold_mouse = cmd.mode == "hold"  # a holding arm is not pulled, and leaving the hold does not jump
        self.viewer.update(Overlay(attractor=cmd.attractor if impedance else None,
                                   stiffness=cmd.stiffness if impedance else None,
                                   variance=pol.get("variance") if pol.get("mode") == "executing" else None,
                                   k_max=self.k_max, trail=self.trail, demos=self.demos, text=text), behind=behind)

    def _keys_to_wire(self, t: float) -> None:
        with self._lock:
            pending, self._pending = self._pending, []
        now = time.monotonic()
        events = []
        for name in pending:
            if name == "reset":
                self.resets += 1
                log.info("Backspace in the viewer: resetting the scene")
                if self.on_reset is not None:
                    self.on_reset()
                continue
            events += self.keys.press(name, now)
        events += self.keys.expire(now)
        for ev in events:
            if isinstance(ev, Motion):
                was = self._deflection.any()
                self._deflection = map_axes(ev.axes, self.mapping).translation
                if was and not self._deflection.any():
                    self._send_feedback(t)  # a zero at once on release, as a device does on a loss
            elif isinstance(ev, Buttons):
                for name in button_events(self._mask, ev.mask, self.mapping) or ("none",):
                    self._buttons_seq = self.buttons.send({"t": t, "state_seq": -1, "buttons": ev.mask,
                                                           "event": name, "source": "device"})
                self._mask = ev.mask
        if self._deflection.any() and now >= self._next_feedback:
            self._send_feedback(t)
            self._next_feedback = now + self.mapping.period

    def _send_feedback(self, t: float) -> None:
        self.feedback.send({"t": t, "state_seq": -1, "translation": self._deflection, "rotation": np.zeros(3),
                            "source": "device", "buttons_seq": self._buttons_seq})

    @property
    def running(self) -> bool:
        return self.viewer.running

    def close(self) -> None:
        self.viewer.close()
