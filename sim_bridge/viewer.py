"""MuJoCo's passive viewer on a running plant: what the policy does, drawn over the arm, and the mouse as a hand.

:class:`PlantViewer` opens ``mujoco.viewer.launch_passive`` on a **mirror** ``MjData`` of the plant's
model: the plant's loop calls :meth:`PlantViewer.update` every tick, and at most ``rate_hz`` times a
second (by its clock) it copies the plant's state into the mirror, draws the overlay and syncs
the window. The plant's own data is never touched by the window's thread, and a sync is skipped
rather than made late (``update(..., behind=True)``), so the viewer does not slow physics below real
time; a plant that cannot keep real time even without it still gets one sync per second.

Overlay (:class:`Overlay`), in the base frame:

- the attractor: a sphere, and a line from the TCP to it;
- the stiffness: three arrows from the TCP along x, y, z, of length ``0.15 m * K_i / k_max``;
- the variance: the colour of the attractor and arrows, green (0, where the policy has data) to red (1);
- the demonstration so far: a polyline through its recorded points (the last :data:`MAX_TRAIL`);
- the modes as text in the top-left corner.

The mouse is the teacher's hand: MuJoCo's perturbation (double-click a link to select it, then
Ctrl + right-drag to pull it) gives a spring force toward the mouse point
(``mujoco.mjv_applyPerturbForce``, computed on the mirror), which is written into the plant's
``xfrc_applied`` of that link, where MuJoCo's own viewer puts it, and held until the next sync. In
kinesthetic mode the arm follows it; in impedance mode the controller resists it. (The scripted
hand and the disturbance force of :class:`sim_bridge.PandaSim` use the hand link's ``xfrc_applied``
too: while they act, a drag of the hand link is overwritten by them.)

Keys: ``key_callback`` is called on the window's thread with a key name (``up``, ``down``, ``left``,
``right``, ``pageup``, ``pagedown``, ``space``, ``enter``) for the GLFW key codes of those keys.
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
             32: "space", 257: "enter", 335: "enter"}
#: most demonstration points drawn
MAX_TRAIL = 400
#: a plant that is always behind still gets a window sync this often [s of wall time]
MAX_SKIP_S = 1.0
#: length of a stiffness arrow at k_max [m]
ARROW_M = 0.15


@dataclass
class Overlay:
    """What to draw over the arm. Positions [m] in the base frame; None: not drawn.

    attractor (3,), stiffness (3,) [N/m], variance in [0, 1], k_max [N/m] scales the arrows,
    trail (N, 3) the demonstration so far, text lines for the top-left corner.
    """

    attractor: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    variance: float | None = None
    k_max: float = 2000.0
    trail: Sequence[np.ndarray] = field(default_factory=list)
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


def draw_overlay(scn: mujoco.MjvScene, tcp: np.ndarray, overlay: Overlay) -> None:
    """Replace the user geoms of ``scn`` with ``overlay`` drawn at the TCP position ``tcp`` (3,) [m]."""
    scn.ngeom = 0
    rgba = variance_rgba(overlay.variance)
    trail = list(overlay.trail)[-MAX_TRAIL:]
    for a, b in zip(trail[:-1], trail[1:]):
        _connector(scn, mujoco.mjtGeom.mjGEOM_LINE, 3.0, a, b, (0.2, 0.5, 1.0, 1.0))
    if overlay.attractor is not None:
        _add(scn, mujoco.mjtGeom.mjGEOM_SPHERE, (0.012, 0, 0), overlay.attractor, np.eye(3), rgba)
        _connector(scn, mujoco.mjtGeom.mjGEOM_LINE, 2.0, tcp, overlay.attractor, rgba)
    if overlay.stiffness is not None:
        k = np.clip(np.asarray(overlay.stiffness, dtype=float), 0.0, None) / max(overlay.k_max, 1e-9)
        for i in range(3):
            if k[i] > 1e-3:
                tip = np.array(tcp, dtype=float)
                tip[i] += ARROW_M * k[i]
                _connector(scn, mujoco.mjtGeom.mjGEOM_ARROW, 0.006, tcp, tip, rgba)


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
            import mujoco.viewer

            launch = mujoco.viewer.launch_passive
        self.sim, self.period, self._clock = sim, 1.0 / rate_hz, clock
        self.mirror = mujoco.MjData(sim.model)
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
            self.handle = launch(sim.model, self.mirror, key_callback=on_key, show_left_ui=False,
                                 show_right_ui=False)
        except Exception as exc:
            raise RenderError(f"cannot open the viewer window ({exc}); it needs a display and GLFW "
                              "(MUJOCO_GL=glfw)") from exc
        cam = self.handle.cam
        cam.lookat[:] = (0.4, 0.0, 0.3)
        cam.distance, cam.azimuth, cam.elevation = 1.7, 150.0, -25.0
        self._next = clock()
        self._last_sync_wall = -float("inf")
        self.syncs = 0
        self.skipped = 0
        self.wrench = np.zeros(6)  # the last perturbation applied [N, N m]
        self.perturbed_body = 0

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
        mujoco.mj_forward(self.sim.model, dst)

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
            self._copy_state()
            scn = self.handle.user_scn
            if scn is not None:
                draw_overlay(scn, self.mirror.site_xpos[self.sim._h.site].copy(), overlay)
        if overlay.text:
            self.handle.set_texts([(None, None, "\n".join(a for a, _ in overlay.text),
                                    "\n".join(b for _, b in overlay.text))])
        self.handle.sync()
        self.apply_perturbation()
        self.syncs += 1
        self._last_sync_wall = time.monotonic()
        return True

    def apply_perturbation(self) -> None:
        """The window's perturbation as a wrench on the plant (see the module docstring), or none."""
        pert = self.handle.perturb
        body = int(pert.select)
        active = pert.active & int(mujoco.mjtPertBit.mjPERT_TRANSLATE | mujoco.mjtPertBit.mjPERT_ROTATE)
        if self.perturbed_body and (not active or body != self.perturbed_body):
            self.sim.data.xfrc_applied[self.perturbed_body] = 0.0
            self.perturbed_body, self.wrench = 0, np.zeros(6)
        if not active or not 0 < body < self.sim.model.nbody:
            return
        self.mirror.xfrc_applied[:] = 0.0
        mujoco.mjv_applyPerturbForce(self.sim.model, self.mirror, pert)
        wrench = self.mirror.xfrc_applied[body].copy()
        self.mirror.xfrc_applied[:] = 0.0
        if np.all(np.isfinite(wrench)):
            # MuJoCo keeps xfrc_applied from step to step: the wrench holds until the next sync
            self.sim.data.xfrc_applied[body] = wrench
            self.perturbed_body, self.wrench = body, wrench

    def release(self) -> None:
        """Let go of the perturbed link, if any."""
        if self.perturbed_body:
            self.sim.data.xfrc_applied[self.perturbed_body] = 0.0
            self.perturbed_body, self.wrench = 0, np.zeros(6)

    def close(self) -> None:
        self.release()
        try:
            self.handle.close()
        except Exception:
            pass
