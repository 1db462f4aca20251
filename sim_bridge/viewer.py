"""MuJoCo's passive viewer on a running plant: what the policy does, drawn over the arm, and the mouse as a hand.

:class:`PlantViewer` opens ``mujoco.viewer.launch_passive`` on a **mirror** ``MjData`` of the plant's
model: the plant's loop calls :meth:`PlantViewer.update` every tick, and at most ``rate_hz`` times a
second (by its clock) it copies the plant's state into the mirror, draws the overlay and syncs
the window. The plant's own data is never touched by the window's thread, and a sync is skipped
rather than made late (``update(..., behind=True)``), so the viewer does not slow physics below real
time; a plant that cannot keep real time even without it still gets one sync per second.

Overlay (:class:`Overlay`), in the base frame:

- the attractor: a sphere of radius :data:`SPHERE_M`, and a bar from the TCP to it;
- the stiffness: three arrows from the TCP along x, y, z, of length ``ARROW_M * K_i / k_max``
  (:data:`ARROW_M` = 0.15 m);
- the variance: the colour of the attractor and arrows, green (0, where the policy has data) to red (1);
- the demonstration so far: a blue polyline through its recorded points (the last :data:`MAX_TRAIL`),
  and earlier demonstrations (``demos``) in a paler blue;
- the modes as text in the top-left corner.

So that the overlay is not hidden inside the hand and the tool (the TCP is between the fingers), the
window draws its own copy of the model in which the hand and every link it carries are translucent
(alpha :data:`HAND_ALPHA`); the plant's model is not changed.

The mouse is the teacher's hand: MuJoCo's perturbation (double-click a link to select it, then
Ctrl + right-drag to pull it) moves a mouse point (``refselpos``), and every sync hands that point to
:meth:`sim_bridge.PandaSim.set_pull`, which pulls the grabbed point of the link every physics step, in robot time
(:func:`sim_bridge.hand.pull_wrench`): a hand's point walks toward the mouse point at :data:`MOUSE_SPEED`, and a
spring of :data:`MOUSE_STIFFNESS`, its force at most :data:`MAX_MOUSE_FORCE_N`, and a damper
:data:`MOUSE_DAMPING` pull the link to it (added to the scripted hand's wrench when on the same link, and counted
in ``f_ext``). When the mouse lets go, the hand goes on to the drag's last point and lets go
:data:`MOUSE_SETTLE_S` after reaching it. So the pull does not depend on how often the window draws, or on how
fast the robot's clock runs against the wall's: a busy plant draws a frame a second late and the mouse point jumps
a long way at once, and the pull is still at most :data:`MAX_MOUSE_FORCE_N`, which from rest cannot move the
grabbed point faster than ``MAX_MOUSE_FORCE_N / MOUSE_DAMPING`` = 0.8 :data:`TCP_SPEED_LIMIT` (a person's hand does
not teleport, and a drag never trips the envelope's speed hold), while the arm is moved along the whole drag.
Ctrl + left-drag (MuJoCo's rotation) is MuJoCo's torque (``mujoco.mjv_applyPerturbForce`` on the mirror, scaled
back onto :data:`MAX_MOUSE_FORCE_N`), held until the next sync. In kinesthetic mode the arm follows the mouse; in
impedance mode the controller resists it. While ``hold_mouse`` is set (the plant holds), nothing pulls (a hand
finishing a drag lets go at once) and the mouse's reference is re-anchored at the link every sync, so the spring
cannot build up while the arm holds; a drag continues from where the arm is when the hold ends (MuJoCo moves the
perturbation's reference by the mouse's motion), so leaving a hold does not jump.

Keys: ``key_callback`` is called on the window's thread with a key name (``up``, ``down``, ``left``,
``right``, ``pageup``, ``pagedown``, ``space``, ``enter``, ``reset`` for Backspace) for the GLFW key
codes of those keys.
Needs a display and GLFW (``MUJOCO_GL=glfw``; under Xvfb with Mesa's llvmpipe on a headless machine).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Sequence

import mujoco
import numpy as np

from .render import RenderError, has_display

if TYPE_CHECKING:
    from .sim import PandaSim

log = logging.getLogger(__name__)

#: GLFW key codes -> key names (glfw.KEY_UP, ...)
GLFW_KEYS = {265: "up", 264: "down", 263: "left", 262: "right", 266: "pageup", 267: "pagedown",
             32: "space", 257: "enter", 335: "enter", 259: "reset"}
#: most demonstration points drawn
MAX_TRAIL = 400
#: a plant that is always behind still gets a window sync this often [s of wall time]
MAX_SKIP_S = 1.0
#: length of a stiffness arrow at k_max [m]
ARROW_M = 0.15
#: MuJoCo draws an ``mjGEOM_ARROW`` this fraction as long as ``mjv_connector`` makes its ``size[2]`` (the distance
#: asked for): measured 0.50 with mujoco 4.2.0 for lengths 0.1-0.3 m; tests/sim_bridge/test_viewer_overlay.py
#: checks the drawn length on the screen
ARROW_DRAWN = 0.5
#: shaft radius of a stiffness arrow [m]
ARROW_WIDTH_M = 0.008
#: radius of the attractor sphere [m]
SPHERE_M = 0.02
#: radius of the bar from the TCP to the attractor, and of the demonstration polyline [m]
BAR_M = 0.004
#: the window is put back on its start camera at every sync until it has set up its own (its default, once it
#: has loaded the model, which a busy machine does late), at most this long after opening [s of wall time]
CAMERA_HOLD_S = 60.0
#: the envelope's TCP speed limit [m/s] (``services.plant.envelope.Envelope.max_tcp_speed``, Panda and FR3 alike;
#: tests/sim_bridge/test_hand.py checks they agree), which the simulated arm enforces with a ``speed_limit`` hold
TCP_SPEED_LIMIT = 0.5
#: the mouse's damper [N s/m] (the project's: with the arm's own 20 N s/m in kinesthetic mode, a drag is
#: followed with a lag of (25 + 20) / MOUSE_STIFFNESS = 0.15 s)
MOUSE_DAMPING = 25.0
#: the mouse's pull is at most this [N]: 0.8 of the force at which the damper alone holds the grabbed point to
#: the TCP speed limit, so no drag at any frame rate moves it faster than 0.4 m/s
MAX_MOUSE_FORCE_N = 0.8 * MOUSE_DAMPING * TCP_SPEED_LIMIT
#: the mouse's spring [N/m] (the project's: the pull reaches MAX_MOUSE_FORCE_N 3.3 cm behind the hand's point)
MOUSE_STIFFNESS = 300.0
#: the hand's point walks toward the mouse point at this speed of robot time [m/s] (the project's): under the speed
#: at which the capped pull drags a kinesthetic arm, MAX_MOUSE_FORCE_N / (MOUSE_DAMPING + SimConfig's
#: kinesthetic_damping 20 N s/m) = 0.22 m/s, so the arm keeps up with the hand, 3 cm behind it (v (25 + 20) / k)
MOUSE_SPEED = 0.2
#: after the mouse lets go, the hand lets go this long after reaching the drag's last point [s of robot time]:
#: about three of the pull's time constants (0.15 s, above), so the arm arrives there
MOUSE_SETTLE_S = 0.5
#: opacity of the hand and the links it carries in the window
HAND_ALPHA = 0.3
#: colours of the demonstration being recorded and of earlier ones
TRAIL_RGBA = (0.1, 0.4, 1.0, 1.0)
DEMO_RGBA = (0.45, 0.65, 1.0, 0.8)


@dataclass
class Overlay:
    """What to draw over the arm. Positions [m] in the base frame; None: not drawn.

    attractor (3,), stiffness (3,) [N/m], variance in [0, 1], k_max [N/m] scales the arrows,
    trail (N, 3) the demonstration so far, demos earlier demonstrations (each (N_i, 3)), text lines for
    the top-left corner.
    """

    attractor: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    variance: float | None = None
    k_max: float = 2000.0
    trail: Sequence[np.ndarray] = field(default_factory=list)
    demos: Sequence[Sequence[np.ndarray]] = field(default_factory=list)
    text: Sequence[tuple[str, str]] = field(default_factory=list)


def variance_rgba(variance: float | None) -> np.ndarray:
    """Green at 0 (data), red at 1 (no data), grey when unknown."""
    if variance is None or not np.isfinite(variance):
        return np.array([0.6, 0.6, 0.6, 0.9], dtype=np.float32)
    v = float(min(max(variance, 0.0), 1.0))
    return np.array([v, 1.0 - v, 0.1, 0.9], dtype=np.float32)


def _add(scn: mujoco.MjvScene, kind: int, size, pos, mat, rgba) -> mujoco.MjvGeom | None:
    if scn.ngeom >= scn.maxgeom:
        return None
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(g, kind, np.asarray(size, dtype=float), np.asarray(pos, dtype=float),
                        np.asarray(mat, dtype=float).reshape(9), np.asarray(rgba, dtype=np.float32))
    scn.ngeom += 1
    return g


def _connector(scn: mujoco.MjvScene, kind: int, width: float, a, b, rgba) -> None:
    g = _add(scn, kind, np.zeros(3), np.zeros(3), np.eye(3), rgba)
    if g is not None:
        mujoco.mjv_connector(g, kind, width, np.asarray(a, dtype=float), np.asarray(b, dtype=float))


def _polyline(scn: mujoco.MjvScene, points: Sequence[np.ndarray], rgba) -> None:
    for a, b in zip(points[:-1], points[1:]):
        if np.linalg.norm(np.subtract(b, a)) > 1e-9:
            _connector(scn, mujoco.mjtGeom.mjGEOM_CAPSULE, BAR_M, a, b, rgba)


def draw_overlay(scn: mujoco.MjvScene, tcp: np.ndarray, overlay: Overlay) -> None:
    """Replace the user geoms of ``scn`` with ``overlay`` drawn at the TCP position ``tcp`` (3,) [m].

    The attractor and the arrows come first, so that a full scene drops demonstration segments, never them.
    """
    scn.ngeom = 0
    rgba = variance_rgba(overlay.variance)
    if overlay.attractor is not None:
        _add(scn, mujoco.mjtGeom.mjGEOM_SPHERE, (SPHERE_M, 0, 0), overlay.attractor, np.eye(3), rgba)
        if np.linalg.norm(np.subtract(overlay.attractor, tcp)) > 1e-9:
            _connector(scn, mujoco.mjtGeom.mjGEOM_CAPSULE, BAR_M, tcp, overlay.attractor, rgba)
    if overlay.stiffness is not None:
        k = np.clip(np.asarray(overlay.stiffness, dtype=float), 0.0, None) / max(overlay.k_max, 1e-9)
        for i in range(3):
            if k[i] > 1e-3:
                tip = np.array(tcp, dtype=float)
                tip[i] += ARROW_M * min(k[i], 1.0) / ARROW_DRAWN  # so that the arrow drawn ends ARROW_M k_i in
                _connector(scn, mujoco.mjtGeom.mjGEOM_ARROW, ARROW_WIDTH_M, tcp, tip, rgba)
    _polyline(scn, list(overlay.trail)[-MAX_TRAIL:], TRAIL_RGBA)
    for demo in overlay.demos:
        _polyline(scn, list(demo)[-MAX_TRAIL:], DEMO_RGBA)


def viewer_model(model: mujoco.MjModel, hand_body: int) -> mujoco.MjModel:
    """A copy of ``model`` in which the geoms of ``hand_body`` and of every body it carries are translucent."""
    import copy

    out = copy.copy(model)
    carried = {hand_body}
    for b in range(hand_body + 1, model.nbody):  # MuJoCo numbers a child after its parent
        if int(model.body_parentid[b]) in carried:
            carried.add(b)
    for g in range(model.ngeom):
        if int(model.geom_bodyid[g]) in carried:
            mat = int(model.geom_matid[g])
            if mat >= 0:  # a material's colour wins over the geom's: take it over, without the shared material
                out.geom_rgba[g] = model.mat_rgba[mat]
                out.geom_matid[g] = -1
            out.geom_rgba[g, 3] = min(float(out.geom_rgba[g, 3]), HAND_ALPHA)
    return out


def start_camera(sim: "PandaSim") -> tuple[np.ndarray, float, float, float]:
    """The window's first view: ``(lookat (3,) [m], distance [m], azimuth [deg], elevation [deg])``, looking at
    the hand (the middle of the window is the hand, where teaching happens)."""
    return sim.data.xpos[sim._h.body].copy(), 1.1, 150.0, -25.0


def capped_wrench(wrench: np.ndarray, max_force: float = MAX_MOUSE_FORCE_N) -> np.ndarray:
    """``wrench`` (6,) [N, N m] scaled (force and torque alike) so that its force is at most ``max_force`` [N]."""
    f = float(np.linalg.norm(wrench[:3]))
    return wrench * (max_force / f) if f > max_force else wrench


class PlantViewer:
    """A passive viewer window on ``sim``; see the module docstring.

    rate_hz: most window syncs per second (wall clock). key_callback: called with a key name.
    launch: ``mujoco.viewer.launch_passive`` (a test may pass another opener).
    """

    def __init__(self, sim: "PandaSim", rate_hz: float = 30.0,
                 key_callback: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, launch: Callable | None = None) -> None:
        if not 1.0 <= rate_hz <= 120.0:
            raise RenderError(f"viewer rate {rate_hz} Hz outside [1, 120]")
        if launch is None:
            if not has_display():
                raise RenderError("no display for the viewer: set DISPLAY (or run under Xvfb), or leave out --viewer")
            from mujoco import viewer as mujoco_viewer

            launch = mujoco_viewer.launch_passive
        self.sim, self.period, self._clock = sim, 1.0 / rate_hz, clock
        self._camera = start_camera(sim)
        self.model = viewer_model(sim.model, sim._h.body)
        self.mirror = mujoco.MjData(self.model)
        self.hold_mouse = False  # set by the caller while the plant holds (see the module docstring)
        self._copy_state()
        self._keys = key_callback

        def on_key(code: int) -> None:
            name = GLFW_KEYS.get(int(code))
            if name is not None and self._keys is not None:
                try:
                    self._keys(name)
                except Exception:  # the window's thread must not die of a handler's bug
                    log.exception("viewer key handler failed")

        try:
            self.handle = launch(self.model, self.mirror, key_callback=on_key, show_left_ui=False,
                                 show_right_ui=False)
        except Exception as exc:
            raise RenderError(f"cannot open the viewer window ({exc}); it needs a display and GLFW "
                              "(MUJOCO_GL=glfw)") from exc
        self._set_camera()
        self._next = clock()
        self._last_sync_wall = -float("inf")
        self.syncs = 0
        self._camera_until = time.monotonic() + CAMERA_HOLD_S
        self._camera_seen_moved = False  # the window has set up its own camera (then ours once more, and done)
        self._camera_settled = False
        self._camera_logged: tuple | None = None
        self._camera_log_at = -float("inf")
        self._text_logged: str | None = None
        self._text_log_at = -float("inf")
        self.skipped = 0
        self.wrench = np.zeros(6)  # the last perturbation applied [N, N m]
        self.perturbed_body = 0
        self._selected = 0

    def _set_camera(self) -> None:
        cam = self.handle.cam
        lookat, cam.distance, cam.azimuth, cam.elevation = self._camera
        cam.lookat[:] = lookat

    def _settle_camera(self) -> None:
        """Until the window has set up its own camera (it does once it has loaded the model), put ours back."""
        cam, (lookat, distance, azimuth, elevation) = self.handle.cam, self._camera
        moved = (not np.allclose(cam.lookat, lookat) or cam.distance != distance or cam.azimuth != azimuth
                 or cam.elevation != elevation)
        self._set_camera()
        if self._camera_seen_moved or time.monotonic() > self._camera_until:
            self._camera_settled = True
            self._log_camera()
        self._camera_seen_moved = self._camera_seen_moved or moved

    def _log_camera(self) -> None:
        """Log the window's camera when it has changed (at most once a second), so that what is on the screen
        can be told from the log (tests/sim_bridge/test_viewer_by_hand.py projects with it)."""
        cam = self.handle.cam
        now = (tuple(round(float(v), 6) for v in cam.lookat), round(float(cam.distance), 6),
               round(float(cam.azimuth), 6), round(float(cam.elevation), 6))
        if now == self._camera_logged or time.monotonic() < self._camera_log_at:
            return
        self._camera_logged, self._camera_log_at = now, time.monotonic() + 1.0
        log.info("viewer camera: lookat %s distance %.6g azimuth %.6g elevation %.6g",
                 ",".join(f"{v:.6g}" for v in now[0]), *now[1:])

    def _log_text(self, text: Sequence[tuple[str, str]]) -> None:
        """Log the corner's text as the window was given it, when it has changed (at most once a second), so that
        what it says can be told from the log (tests/sim_bridge/test_viewer_loaded.py reads it)."""
        line = "; ".join(f"{a}: {b}" for a, b in text)
        if line == self._text_logged or time.monotonic() < self._text_log_at:
            return
        self._text_logged, self._text_log_at = line, time.monotonic() + 1.0
        log.info("viewer text: %s", line)

    def _copy_state(self) -> None:
        src, dst = self.sim.data, self.mirror
        dst.time = src.time
        dst.qpos[:] = src.qpos
        dst.qvel[:] = src.qvel
        if src.act.size:
            dst.act[:] = src.act
        if src.mocap_pos.size:
            dst.mocap_pos[:] = src.mocap_pos
            dst.mocap_quat[:] = src.mocap_quat
        mujoco.mj_forward(self.model, dst)

    @property
    def running(self) -> bool:
        return self.handle.is_running()

    def update(self, overlay: Overlay, behind: bool = False) -> bool:
        """Sync the window if one is due; ``behind``: the plant is late, skip it. True if it synced."""
        now = self._clock()
        if now < self._next:
            return False
        self._next = max(self._next + self.period, now)
        if behind and time.monotonic() - self._last_sync_wall < MAX_SKIP_S:
            self.skipped += 1
            return False
        if not self.handle.is_running():
            self.release()
            return False
        with self.handle.lock():
            if not self._camera_settled:
                self._settle_camera()
            self._log_camera()  # the camera shown: ours from the first sync (it is put back while settling)
            self._copy_state()
            scn = self.handle.user_scn
            if scn is not None:
                draw_overlay(scn, self.mirror.site_xpos[self.sim._h.site].copy(), overlay)
        if overlay.text:
            self.handle.set_texts([(None, None, "\n".join(a for a, _ in overlay.text),
                                    "\n".join(b for _, b in overlay.text))])
            self._log_text(overlay.text)
        self.handle.sync()
        self.apply_perturbation()
        self.syncs += 1
        self._last_sync_wall = time.monotonic()
        return True

    def reanchor(self) -> None:
        """Put the perturbation's reference at the selected link as it is now: the mouse spring is unstretched.

        MuJoCo's spring pulls the selection point (``xpos + xmat @ localpos`` of the link) toward
        ``refselpos``, and a drag moves ``refpos`` and ``refselpos`` by the mouse's motion; so after this the
        drag goes on from where the link is.
        """
        pert, d = self.handle.perturb, self.mirror
        body = int(pert.select)
        if not 0 < body < self.model.nbody:
            return
        with self.handle.lock():
            sel = d.xpos[body] + d.xmat[body].reshape(3, 3) @ np.asarray(pert.localpos)
            pert.refselpos[:] = sel
            pert.refpos[:] = d.xipos[body]
            pert.refquat[:] = d.xquat[body]

    def apply_perturbation(self) -> None:
        """The window's perturbation as a pull or a wrench on the plant (see the module docstring), or none."""
        pert = self.handle.perturb
        body = int(pert.select)
        if body != self._selected:  # a double-click selected a link (or let go of one): say so
            self._selected = body
            if 0 < body < self.model.nbody:
                log.info("viewer: link %s selected; Ctrl + right-drag pulls it",
                         mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, body) or body)
        active = pert.active & int(mujoco.mjtPertBit.mjPERT_TRANSLATE | mujoco.mjtPertBit.mjPERT_ROTATE)
        grabbed = bool(active) and 0 < body < self.model.nbody
        if self.hold_mouse:  # nothing pulls a holding arm, not even a hand finishing a drag
            if self.sim.perturbation[0]:
                self.sim.clear_perturbation()
            self.perturbed_body, self.wrench = 0, np.zeros(6)
            if grabbed:
                self.reanchor()
            return
        if self.perturbed_body and (not active or body != self.perturbed_body):
            self.release(finish=not active)
        if not grabbed:
            return
        if active & int(mujoco.mjtPertBit.mjPERT_TRANSLATE):  # the mouse's pull, in robot time (see above)
            if self.sim.set_pull(body, pert.localpos, pert.refselpos, MOUSE_STIFFNESS, MOUSE_DAMPING,
                                 MAX_MOUSE_FORCE_N, MOUSE_SPEED):
                self.perturbed_body, self.wrench = self.sim.perturbation
            return
        self.mirror.xfrc_applied[:] = 0.0
        mujoco.mjv_applyPerturbForce(self.model, self.mirror, pert)
        wrench = capped_wrench(self.mirror.xfrc_applied[body].copy())
        self.mirror.xfrc_applied[:] = 0.0
        if np.all(np.isfinite(wrench)) and self.sim.set_perturbation(body, wrench):
            # held by the plant from step to step until the next sync
            self.perturbed_body, self.wrench = body, wrench

    def release(self, finish: bool = False) -> None:
        """Let go of the perturbed link, if any; ``finish``: the mouse let go, and a pull goes on to the drag's last
        point first (:meth:`sim_bridge.PandaSim.end_pull`)."""
        if self.perturbed_body:
            if not (finish and self.sim.end_pull(MOUSE_SETTLE_S)):
                self.sim.clear_perturbation()
            self.perturbed_body, self.wrench = 0, np.zeros(6)

    def close(self) -> None:
        self.release()
        try:
            self.handle.close()
        except Exception:
            pass
