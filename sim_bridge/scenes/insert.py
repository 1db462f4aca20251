"""``insert``: a square peg held at the TCP above a square socket with a small clearance.

The socket is four walls on the table around a square hole of width
``peg width + insert_clearance`` and depth ``insert_depth``, centred at
``insert_socket`` (the table is the hole's floor). Like a real socket it has a
lead-in: the top ``CHAMFER`` of each wall is bevelled at 45°, so the mouth is
``2 * CHAMFER`` wider than the hole and a peg landing within the bevel is guided
down into the straight part, which keeps the small clearance. Each bevel is a
thin box tilted by 45° about the wall's long axis. The socket is smooth plastic
(friction ``SOCKET_FRICTION``, used over the peg's by priority).

The peg (20 mm square) reaches 40 mm beyond the TCP along the tool axis.
Insertion depth is how far the peg tip is below the socket's top while the tip is
within the footprint of the opening at its height (the hole below the bevel, the
widening bevel above it); the task counts as done at ``insert_success_depth``,
which lies in the straight part: the peg is seated only when it has passed the
bevel and is held by the walls with the small clearance. The goal is the TCP
position of a fully inserted peg.

With ``insert_tilt`` θ > 0 the socket is turned by θ about the base y axis: its axis is
a = (sin θ, 0, cos θ), it stands on a floor plate of its own (the hole's floor, ``TILTED_BASE`` above the
table so the tilted walls clear it), depth is measured along a and the opening across it, and the goal
orientation is the start's (tool pointing down) turned by θ about y (``goal_quat`` in :meth:`info`).
θ = 0 builds exactly the upright scene.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from .base import DOWN_QUAT, FIXTURE, TOOL, Scene, add_geom, tolist

PEG_HALF = 0.01  # half width of the square peg [m]
PEG_REACH = 0.04  # peg tip beyond the TCP along the tool axis [m]
PEG_BACK = 0.01  # peg extends this far behind the TCP [m]
WALL = 0.02  # wall thickness [m]
CHAMFER = 0.006  # lead-in bevel at the top of each wall: width = height (45°) [m]
BEVEL_THICK = 0.004  # thickness of the tilted box that forms a bevel [m]
SOCKET_FRICTION = 0.3  # plastic socket [-]
AXIS = np.array([0.0, 0.0, 1.0])
TILTED_BASE = 0.012  # height of a tilted socket's hole floor over the table [m]
FLOOR_THICK = 0.004  # a tilted socket's floor plate [m]


class InsertScene(Scene):
    """Peg-in-hole; the socket is a mocap body so a reset offset can move it."""

    name = "insert"
    start_quat = DOWN_QUAT
    #: the peg's tip, PEG_REACH below the TCP: on the hole's floor (the table) at the goal
    tool_reach = PEG_REACH

    @property
    def hole_half(self) -> float:
        return PEG_HALF + self.config.insert_clearance / 2

    @property
    def tilt(self) -> float:
        return float(self.config.insert_tilt)

    @property
    def axis(self) -> np.ndarray:
        """The hole's axis, out of the hole (3,) (unit)."""
        if not self.tilt:
            return AXIS
        return np.array([math.sin(self.tilt), 0.0, math.cos(self.tilt)])

    @property
    def socket_quat(self) -> np.ndarray:
        """The socket's orientation (4,) wxyz: θ about the base y axis."""
        return np.array([math.cos(self.tilt / 2), 0.0, math.sin(self.tilt / 2), 0.0])

    @property
    def floor_pos(self) -> np.ndarray:
        """Centre of the hole's floor this reset [m]."""
        x, y = self.config.insert_socket
        return np.array([x, y, TILTED_BASE if self.tilt else 0.0]) + self.offset

    @property
    def socket_pos(self) -> np.ndarray:
        """Centre of the hole's mouth this reset [m]."""
        if self.tilt:
            return self.floor_pos + self.axis * self.config.insert_depth
        x, y = self.config.insert_socket
        return np.array([x, y, self.config.insert_depth]) + self.offset

    def goal(self) -> np.ndarray:
        """TCP position with the peg tip on the hole's floor [m]."""
        return self.socket_pos + self.axis * (PEG_REACH - self.config.insert_depth)

    def goal_quat(self) -> np.ndarray:
        """TCP orientation (4,) wxyz of a peg along the hole's axis: the start's turned by θ about y."""
        c, s = math.cos(self.tilt / 2), math.sin(self.tilt / 2)
        w, x, y, z = self.start_quat
        return np.array([c * w - s * y, c * x + s * z, c * y + s * w, c * z - s * x])

    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.goal() + np.asarray(self.config.insert_start_offset), self.start_quat.copy()

    def build(self, spec: mujoco.MjSpec, tool: mujoco.MjsBody) -> None:
        depth = self.config.insert_depth
        x, y = self.config.insert_socket
        socket = spec.worldbody.add_body(name="socket", pos=[x, y, 0.0], mocap=True)
        hh = self.hole_half
        c = min(CHAMFER, depth / 2)
        rgba = (0.85, 0.85, 0.8, 1)
        plastic = dict(bits=FIXTURE, priority=1, friction=[SOCKET_FRICTION, 0.005, 0.0001])
        lo = depth - c  # the straight part of the hole ends (and the bevel begins) at this height
        tilt = math.sqrt(0.5)  # cos 45° = sin 45°
        for axis in (0, 1):  # walls normal to x (axis 0) and to y (axis 1)
            for s in (-1, 1):
                tag = f"{'xy'[axis]}{s:+d}"

                def at(normal: float, along: float, z: float) -> list[float]:
                    return [s * normal, along, z] if axis == 0 else [along, s * normal, z]

                def half(normal: float, along: float, z: float) -> list[float]:
                    return [normal, along, z] if axis == 0 else [along, normal, z]

                # the x walls run the full length; the y walls fit between them
                span = hh + WALL if axis == 0 else hh
                # inner straight part, under the bevel
                add_geom(socket, f"wall_{tag}", "box", half(WALL / 2, span, lo / 2),
                         pos=at(hh + WALL / 2, 0, lo / 2), rgba=rgba, **plastic)
                # outer part beside the bevel, up to the socket's top
                add_geom(socket, f"rim_{tag}", "box", half((WALL - c) / 2, span, c / 2),
                         pos=at(hh + c + (WALL - c) / 2, 0, lo + c / 2), rgba=rgba, **plastic)
                # the bevel: its inner face runs from the hole's edge at ``lo`` out to ``hh + c`` at the top
                mid = np.array([hh + c / 2, lo + c / 2])
                inward = np.array([tilt, -tilt])  # into the wall's material (away from the opening, down)
                cx, cz = mid + inward * BEVEL_THICK / 2
                angle = s * math.pi / 4 if axis == 0 else -s * math.pi / 4
                q = ([math.cos(angle / 2), 0, math.sin(angle / 2), 0] if axis == 0
                     else [math.cos(angle / 2), math.sin(angle / 2), 0, 0])
                add_geom(socket, f"bevel_{tag}", "box",
                         half(BEVEL_THICK / 2, hh + c, c * math.sqrt(2) / 2), pos=at(cx, 0, cz), quat=q,
                         rgba=(0.8, 0.8, 0.72, 1), **plastic)
        if self.tilt:  # the hole's own floor, under the walls
            add_geom(socket, "floor", "box", [hh + WALL, hh + WALL, FLOOR_THICK / 2], pos=[0, 0, -FLOOR_THICK / 2],
                     rgba=rgba, **plastic)
        add_geom(tool, "peg", "box", [PEG_HALF, PEG_HALF, (PEG_REACH + PEG_BACK) / 2],
                 pos=[0, 0, (PEG_REACH - PEG_BACK) / 2], rgba=(0.9, 0.3, 0.1, 1), bits=TOOL, mass=0.05)

    def bind(self, model: mujoco.MjModel) -> None:
        self.mocap_id = model.body("socket").mocapid[0]
        self.tool_id = model.body("tool").id

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        if self.tilt:
            data.mocap_pos[self.mocap_id] = self.floor_pos
            data.mocap_quat[self.mocap_id] = self.socket_quat
            return
        data.mocap_pos[self.mocap_id] = self.socket_pos - AXIS * self.config.insert_depth
        data.mocap_quat[self.mocap_id] = (1, 0, 0, 0)

    def tip(self, data: mujoco.MjData) -> np.ndarray:
        """Peg tip position [m]: TCP plus the tool axis (TCP z) times the peg reach."""
        r = data.xmat[self.tool_id].reshape(3, 3)
        return data.xpos[self.tool_id] + r[:, 2] * PEG_REACH

    def depth(self, data: mujoco.MjData) -> float:
        """Insertion depth of the peg tip below the socket mouth [m] (0 outside the hole)."""
        tip = self.tip(data)
        mouth = self.socket_pos
        if self.tilt:  # in the socket's frame: across its axis, and along it
            c, s = math.cos(self.tilt), math.sin(self.tilt)
            d = tip - mouth
            lateral = np.array([c * d[0] - s * d[2], d[1]])
            below = float(-(d @ self.axis))
        else:
            lateral = tip[:2] - mouth[:2]
            below = float((mouth - tip) @ AXIS)
        # the opening at the tip's height: the hole, widened by the bevel near the top
        c = min(CHAMFER, self.config.insert_depth / 2)
        opening = self.hole_half + max(0.0, c - max(below, 0.0))
        if np.max(np.abs(lateral)) > opening:
            return 0.0
        return max(0.0, below)

    def task(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        d = self.depth(data)
        return {"insertion_depth": d, "inserted": bool(d >= self.config.insert_success_depth),
                "peg_tip": tolist(self.tip(data))}

    def info(self) -> dict[str, Any]:
        out = super().info()
        out.update({"goal": tolist(self.goal()), "socket_pos": tolist(self.socket_pos),
                    "socket_axis": tolist(self.axis), "socket_tilt": self.tilt,
                    "goal_quat": tolist(self.goal_quat()), "clearance": self.config.insert_clearance,
                    "hole_width": 2 * self.hole_half, "peg_width": 2 * PEG_HALF,
                    "hole_depth": self.config.insert_depth, "success_depth": self.config.insert_success_depth,
                    "peg_reach": PEG_REACH,
                    "chamfer": min(CHAMFER, self.config.insert_depth / 2),
                    "mouth_width": 2 * (self.hole_half + min(CHAMFER, self.config.insert_depth / 2))})
        return out
