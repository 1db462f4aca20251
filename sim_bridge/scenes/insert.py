"""``insert``: a square peg held at the TCP above a square socket with a small clearance.

The socket is four walls on the table around a square hole of width
``peg width + insert_clearance`` and depth ``insert_depth``, centred at
``insert_socket`` (the table is the hole's floor). The peg (20 mm square) reaches
40 mm beyond the TCP along the tool axis. Insertion depth is how far the peg tip
is below the socket's top while the tip is within the hole's footprint; the task
counts as done at ``insert_success_depth``. The goal is the TCP position of a
fully inserted peg.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from .base import DOWN_QUAT, FIXTURE, TOOL, Scene, add_geom, tolist

PEG_HALF = 0.01  # half width of the square peg [m]
PEG_REACH = 0.04  # peg tip beyond the TCP along the tool axis [m]
PEG_BACK = 0.01  # peg extends this far behind the TCP [m]
WALL = 0.015  # wall thickness [m]
AXIS = np.array([0.0, 0.0, 1.0])


class InsertScene(Scene):
    """Peg-in-hole; the socket is a mocap body so a reset offset can move it."""

    name = "insert"
    start_quat = DOWN_QUAT

    @property
    def hole_half(self) -> float:
        return PEG_HALF + self.config.insert_clearance / 2

    @property
    def socket_pos(self) -> np.ndarray:
        """Centre of the hole's mouth this reset [m]."""
        x, y = self.config.insert_socket
        return np.array([x, y, self.config.insert_depth]) + self.offset

    def goal(self) -> np.ndarray:
        """TCP position with the peg tip on the hole's floor [m]."""
        return self.socket_pos + AXIS * (PEG_REACH - self.config.insert_depth)

    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.goal() + np.asarray(self.config.insert_start_offset), self.start_quat.copy()

    def build(self, spec: mujoco.MjSpec, tool: mujoco.MjsBody) -> None:
        depth = self.config.insert_depth
        x, y = self.config.insert_socket
        socket = spec.worldbody.add_body(name="socket", pos=[x, y, 0.0], mocap=True)
        hh = self.hole_half
        rgba = (0.85, 0.85, 0.8, 1)
        for s in (-1, 1):
            add_geom(socket, f"wall_x{s:+d}", "box", [WALL / 2, hh + WALL, depth / 2],
                     pos=[s * (hh + WALL / 2), 0, depth / 2], rgba=rgba, bits=FIXTURE)
            add_geom(socket, f"wall_y{s:+d}", "box", [hh, WALL / 2, depth / 2],
                     pos=[0, s * (hh + WALL / 2), depth / 2], rgba=rgba, bits=FIXTURE)
        add_geom(tool, "peg", "box", [PEG_HALF, PEG_HALF, (PEG_REACH + PEG_BACK) / 2],
                 pos=[0, 0, (PEG_REACH - PEG_BACK) / 2], rgba=(0.9, 0.3, 0.1, 1), bits=TOOL, mass=0.05)

    def bind(self, model: mujoco.MjModel) -> None:
        self.mocap_id = model.body("socket").mocapid[0]
        self.tool_id = model.body("tool").id

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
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
        lateral = tip[:2] - mouth[:2]
        if np.max(np.abs(lateral)) > self.hole_half:
            return 0.0
        return float(max(0.0, (mouth - tip) @ AXIS))

    def task(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        d = self.depth(data)
        return {"insertion_depth": d, "inserted": bool(d >= self.config.insert_success_depth),
                "peg_tip": tolist(self.tip(data))}

    def info(self) -> dict[str, Any]:
        out = super().info()
        out.update({"goal": tolist(self.goal()), "socket_pos": tolist(self.socket_pos),
                    "socket_axis": tolist(AXIS), "clearance": self.config.insert_clearance,
                    "hole_width": 2 * self.hole_half, "peg_width": 2 * PEG_HALF,
                    "hole_depth": self.config.insert_depth, "success_depth": self.config.insert_success_depth,
                    "peg_reach": PEG_REACH})
        return out
