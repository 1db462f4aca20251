"""The plant's readout at one instant."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class PlantState:
    """Everything a policy, a recorder or a judge reads from the plant.

    t: simulated time since reset [s].
    tcp_pos: (3,) TCP position [m], base frame.
    tcp_quat: (4,) TCP orientation, wxyz.
    twist: (6,) TCP velocity, linear [m/s] then angular [rad/s], base frame.
    q: (7,) arm joint angles [rad]; dq: (7,) joint velocities [rad/s].
    f_ext: (3,) estimated external force the environment applies at the TCP [N]
        (from the joint-space external torques, as a torque-sensing arm estimates it).
    tau: (7,) commanded joint torques of the last step [N m].
    mode: controller mode, "impedance" | "kinesthetic" | "hold".
    task: JSON-able task readout of the scene (see ``scene_info``/README).
    gripper_width: the hand's width [m] in a scene with actuated fingers (sim_bridge.gripper); None elsewhere.
    """

    t: float
    tcp_pos: np.ndarray
    tcp_quat: np.ndarray
    twist: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    f_ext: np.ndarray
    tau: np.ndarray
    mode: str
    task: dict[str, Any] = field(default_factory=dict)
    gripper_width: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able mapping (arrays become lists)."""
        out: dict[str, Any] = {}
        for name in ("t", "tcp_pos", "tcp_quat", "twist", "q", "dq", "f_ext", "tau", "mode", "task"):
            v = getattr(self, name)
            out[name] = v.tolist() if isinstance(v, np.ndarray) else v
        if self.gripper_width is not None:
            out["gripper_width"] = self.gripper_width
        return out
