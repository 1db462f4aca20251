"""``unplug``: the hand holds a plug seated in a socket; a pull along the socket axis frees it.

The socket is a block on the table whose face centre is ``SimConfig.unplug_socket``;
its axis (the way out) is +z. The plug is a cylinder held rigidly at the TCP. While
seated, a weld equality between the socket and the plug stands for the socket's
grip (it resists push, shear and twist, as a seated plug does); after each step
the weld's constraint force along the axis is read, and once the pull exceeds
``unplug_release_force`` the weld is switched off for good: a sudden loss of
resistance, as when a real plug comes free. After release the plug body collides
with the socket face and the table like any tool.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from .base import DOWN_QUAT, FIXTURE, TOOL, Scene, add_geom, tolist

PLUG_RADIUS = 0.018  # [m]
PLUG_HALF_LENGTH = 0.02  # plug body extends +-0.02 m about the TCP along the tool axis [m]
SEAT_GAP = 0.001  # plug body bottom to socket face when seated [m]
SOCKET_HALF_WIDTH = 0.04  # [m]
AXIS = np.array([0.0, 0.0, 1.0])


class UnplugScene(Scene):
    """Plug seated in a socket; goal ``unplug_goal_offset`` away from the start TCP."""

    name = "unplug"
    start_quat = DOWN_QUAT
    #: the plug body's face, PLUG_HALF_LENGTH below the TCP (the pins collide with nothing)
    tool_reach = PLUG_HALF_LENGTH

    def __init__(self, config) -> None:
        super().__init__(config)
        self.seated = True
        self.pull = 0.0
        self.released_at: float | None = None

    @property
    def socket_pos(self) -> np.ndarray:
        """Centre of the socket face this reset [m]."""
        return np.asarray(self.config.unplug_socket) + self.offset

    def start_pose(self) -> tuple[np.ndarray, np.ndarray]:
        seat = self.socket_pos + AXIS * (PLUG_HALF_LENGTH + SEAT_GAP)
        return seat, self.start_quat.copy()

    def build(self, spec: mujoco.MjSpec, tool: mujoco.MjsBody) -> None:
        face = np.asarray(self.config.unplug_socket)
        socket = spec.worldbody.add_body(name="socket", pos=face.tolist(), mocap=True)
        h = face[2]
        if h > 0.002:
            add_geom(socket, "socket_block", "box", [SOCKET_HALF_WIDTH, SOCKET_HALF_WIDTH, h / 2],
                     pos=[0, 0, -h / 2], rgba=(0.95, 0.95, 0.92, 1), bits=FIXTURE)
        add_geom(socket, "socket_recess", "cylinder", [0.02, 0.0015], pos=[0, 0, -0.001],
                 rgba=(0.3, 0.3, 0.3, 1), bits={"contype": 0, "conaffinity": 0})
        add_geom(tool, "plug_body", "cylinder", [PLUG_RADIUS, PLUG_HALF_LENGTH], rgba=(0.1, 0.1, 0.1, 1),
                 bits=TOOL, mass=0.05)
        for side in (-1, 1):
            add_geom(tool, f"plug_pin{side:+d}", "capsule", [0.0024, 0.006],
                     pos=[0.0095 * side, 0, PLUG_HALF_LENGTH + 0.006], rgba=(0.8, 0.8, 0.8, 1),
                     bits={"contype": 0, "conaffinity": 0}, mass=0.001)
        seat = [0.0, 0.0, PLUG_HALF_LENGTH + SEAT_GAP]
        eq = spec.add_equality(name="plug_seat", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                               name1="socket", name2=tool.name)
        eq.data = [0, 0, 0, *seat, *DOWN_QUAT.tolist(), 1.0, 0.0]
        eq.solref = [0.005, 1.0]

    def bind(self, model: mujoco.MjModel) -> None:
        self.eq_id = model.equality("plug_seat").id
        self.mocap_id = model.body("socket").mocapid[0]
        self.tool_id = model.body("tool").id

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        data.mocap_pos[self.mocap_id] = self.socket_pos
        data.mocap_quat[self.mocap_id] = (1, 0, 0, 0)
        data.eq_active[self.eq_id] = 1
        self.seated = True
        self.pull = 0.0
        self.released_at = None

    def after_step(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        if not self.seated:
            return
        # equality rows come first among the constraints and this weld is the only equality:
        # rows 0..2 are its force on body1 (the socket) in the base frame, so the pull on the
        # plug along the axis is f . axis
        if data.nefc < 6 or data.efc_type[0] != mujoco.mjtConstraint.mjCNSTR_EQUALITY \
                or data.efc_id[0] != self.eq_id:
            return
        f = data.efc_force
        self.pull = float(f[0] * AXIS[0] + f[1] * AXIS[1] + f[2] * AXIS[2])
        if self.pull > self.config.unplug_release_force:
            data.eq_active[self.eq_id] = 0
            self.seated = False
            self.released_at = float(data.time)

    def task(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, Any]:
        return {"plug_seated": self.seated, "plug_pos": tolist(data.xpos[self.tool_id]),
                "pull_force": self.pull if self.seated else 0.0, "released_at": self.released_at}

    def info(self) -> dict[str, Any]:
        out = super().info()
        start, _ = self.start_pose()
        out.update({"goal": tolist(start + np.asarray(self.config.unplug_goal_offset)),
                    "socket_pos": tolist(self.socket_pos), "socket_axis": tolist(AXIS),
                    "release_force": self.config.unplug_release_force, "goal_tolerance": 0.03})
        return out
