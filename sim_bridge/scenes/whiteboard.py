"""``whiteboard``: a vertical board facing the robot and a wiping tip at the TCP.

The board surface is the plane x = ``board_center[0]`` (normal -x, towards the
robot), ``board_size`` wide (y) and high (z), divided into square cells of
``board_cell``. The hand points down, as in the other scenes, and holds an eraser
whose wiping face looks forward: a sphere of radius 15 mm whose front point is
``TIP_OFFSET`` = 55 mm ahead of the TCP along the hand's x axis (base +x at the
start orientation). The Panda's wrist cannot point the hand itself at a board this
close (joint 6 runs into its limit), and a forward-looking eraser also leaves the
contact force in line with the TCP, so it adds no torque about it. The TCP starts
with the eraser 3 cm in front of the board. After every
step the normal force between tip and board is summed over their contacts
(``mj_contactForce`` after ``mj_step2``) and averaged over ``force_window``,
because sliding contact force flickers from step to step; the cell under the
contact is marked wiped while that average is at least ``wipe_force``. That readout runs every physics step, so
it is one compiled call (:func:`_readout`, with ``mj_contactForce`` called straight into MuJoCo's C library,
:mod:`sim_bridge.mjc`) on the contact list's ``geom`` and ``pos`` arrays, in the order and with the arithmetic
of the Python it replaced; the running sum's refresh once a window stays numpy's ``sum``.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numba
import numpy as np

from ..mjc import mj_contactForce
from .base import DOWN_QUAT, FIXTURE, TOOL, Scene, add_geom, tolist

TIP_RADIUS = 0.015  # [m]
BOARD_THICKNESS = 0.02  # [m]
BOARD_FRICTION = 0.2
TIP_OFFSET = 0.055  # eraser front point ahead of the TCP along the hand x axis [m]
NORMAL = np.array([-1.0, 0.0, 0.0])

# the readout's state vector: running sum [N], steps counted, 1.0 while tip and board touch, the contact point (3,)
_SUM, _K, _TOUCH, _POINT = 0, 1, 2, 3
_NO_GEOM = np.zeros((0, 2), dtype=np.int32)
_NO_POS = np.zeros((0, 3))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _mark(st, wiped, params):
    """Mark the cell under the contact point wiped when the averaged force is at least the threshold.

    st: the state vector; wiped (ny, nz) bool; params: window, wipe_force [N], the grid's corner (y, z) [m], the
    cell's size [m]."""
    if st[_TOUCH] == 0.0:
        return
    n = min(st[_K], params[0])
    force = st[_SUM] / n if n else 0.0
    if force >= params[1]:
        i = int((st[_POINT + 1] - params[2]) // params[4])
        j = int((st[_POINT + 2] - params[3]) // params[4])
        if 0 <= i < wiped.shape[0] and 0 <= j < wiped.shape[1]:
            wiped[i, j] = True


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _readout(mp, dp, geom, pos, tip, board, st, forces, wiped, params, buf):
    """One step's readout: the tip-board normal force summed over their contacts (``mj_contactForce`` of each)
    into the window ``forces``, the state ``st`` updated, and the cell marked (:func:`_mark`); True (the cell not
    yet marked) on the window's last slot, where the caller first refreshes the running sum.

    mp, dp: the ``MjModel``/``MjData`` addresses; geom (ncon, 2) int32, pos (ncon, 3) [m]: the contacts' geoms and
    points; tip, board: geom ids; buf (6,): ``mj_contactForce``'s result."""
    total = 0.0
    last = -1
    for i in range(geom.shape[0]):
        a = geom[i, 0]
        b = geom[i, 1]
        if (a == tip and b == board) or (a == board and b == tip):
            mj_contactForce(mp, dp, np.int32(i), buf.ctypes.data)
            total += buf[0]
            last = i
    window = forces.shape[0]
    k = int(st[_K])
    slot = k % window
    st[_SUM] += total - forces[slot]
    forces[slot] = total
    st[_K] = k + 1
    if last >= 0:
        st[_TOUCH] = 1.0
        for j in range(3):
            st[_POINT + j] = pos[last, j]
    else:
        st[_TOUCH] = 0.0
    if slot == window - 1:
        return True
    _mark(st, wiped, params)
    return False


class WhiteboardScene(Scene):
    """Wiping; task state reports the averaged normal force and the wiped cells."""

    name = "whiteboard"
    #: the wiper, a sphere of TIP_RADIUS on the hand's x axis at the TCP's height (the eraser arm collides with nothing)
    tool_reach = TIP_RADIUS

    def __init__(self, config) -> None:
        super().__init__(config)
        w, h = config.board_size
        self.shape = (max(1, int(round(w / config.board_cell))), max(1, int(round(h / config.board_cell))))
        self.wiped = np.zeros(self.shape, dtype=bool)
        self.window = max(1, int(round(config.force_window / config.timestep)))
        self.forces = np.zeros(self.window)
        self._st = np.zeros(6)
        self._buf = np.zeros(6)
        c = config.board_center
        self._origin = (c[1] - w / 2, c[2] - h / 2)  # lower-left corner of the cell grid (y, z) [m]
        self._params = np.array([self.window, config.wipe_force, *self._origin, config.board_cell], dtype=float)

    @property
    def k(self) -> int:
        """Physics steps read since the reset."""
        return int(self._st[_K])

    @property
    def contact_point(self) -> np.ndarray | None:
        """The last tip-board contact's point (3,) [m] of the last step, None without contact."""
        return self._st[_POINT:].copy() if self._st[_TOUCH] else None

    start_quat = DOWN_QUAT

    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        c = np.asarray(self.config.board_center)
        w, h = self.config.board_size
        return c + np.array([-TIP_OFFSET - 0.03, -0.3 * w, 0.3 * h]), self.start_quat.copy()

    def build(self, spec: mujoco.MjSpec, tool: mujoco.MjsBody) -> None:
        c = np.asarray(self.config.board_center)
        w, h = self.config.board_size
        board = spec.worldbody.add_body(name="board", pos=(c + [BOARD_THICKNESS / 2, 0, 0]).tolist())
        add_geom(board, "board_surface", "box", [BOARD_THICKNESS / 2, w / 2, h / 2], rgba=(0.97, 0.97, 0.97, 1),
                 bits=FIXTURE, priority=1, friction=[BOARD_FRICTION, 0.005, 0.0001])
        for side in (-1, 1):
            add_geom(board, f"board_leg{side:+d}", "box", [0.01, 0.01, (c[2] - h / 2) / 2],
                     pos=[0.01, side * (w / 2 - 0.01), -h / 2 - (c[2] - h / 2) / 2], rgba=(0.4, 0.4, 0.4, 1),
                     bits={"contype": 0, "conaffinity": 0})
        add_geom(tool, "eraser_arm", "box", [(TIP_OFFSET - TIP_RADIUS) / 2, 0.006, 0.006],
                 pos=[(TIP_OFFSET - TIP_RADIUS) / 2, 0, 0], rgba=(0.3, 0.3, 0.3, 1),
                 bits={"contype": 0, "conaffinity": 0}, mass=0.01)
        add_geom(tool, "wiper", "sphere", [TIP_RADIUS], pos=[TIP_OFFSET - TIP_RADIUS, 0, 0], rgba=(0.2, 0.3, 0.9, 1),
                 bits=TOOL, mass=0.03)

    def bind(self, model: mujoco.MjModel) -> None:
        self.tip_geom = model.geom("wiper").id
        self.board_geom = model.geom("board_surface").id
        self._model_address = model._address

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.wiped[:] = False
        self.forces[:] = 0
        self._st[:] = 0.0

    def after_step(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        if data.ncon:
            contact = data.contact  # one view of the contact list per step (it is rebuilt on access)
            geom, pos = contact.geom, contact.pos
        else:
            geom, pos = _NO_GEOM, _NO_POS
        if _readout(self._model_address, data._address, geom, pos, self.tip_geom, self.board_geom, self._st,
                    self.forces, self.wiped, self._params, self._buf):
            self._st[_SUM] = float(self.forces.sum())  # refresh the running sum once a window against round-off
            _mark(self._st, self.wiped, self._params)

    def normal_force(self) -> float:
        """Normal force tip-board averaged over the last ``force_window`` [N]."""
        n = min(self.k, self.window)
        return float(self._st[_SUM]) / n if n else 0.0

    def task(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        cells = np.argwhere(self.wiped)
        return {"normal_force": self.normal_force(), "in_contact": self.contact_point is not None,
                "contact_point": None if self.contact_point is None else tolist(self.contact_point),
                "wiped_fraction": float(self.wiped.mean()), "wiped_cells": cells.tolist()}

    def info(self) -> dict[str, Any]:
        out = super().info()
        out.update({"board_point": tolist(self.config.board_center), "board_normal": tolist(NORMAL),
                    "board_size": list(self.config.board_size), "cell_size": self.config.board_cell,
                    "cells_shape": list(self.shape), "wipe_force": self.config.wipe_force,
                    "cell_axes": ["y", "z"], "tip_radius": TIP_RADIUS,
                    "tip_offset": [TIP_OFFSET, 0.0, 0.0],
                    "tcp_x_at_contact": float(self.config.board_center[0] - TIP_OFFSET)})
        return out
